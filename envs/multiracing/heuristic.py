"""Scripted racing driver: pure pursuit along the centre line with speed control.

It reads the vector observation only (pure pursuit needs the centre line's
bearing ahead, which the vector observation carries), so it plays any car.
It decides steering, gas and brake and emits them in the env's symmetric
action layout (:func:`envs.multiracing.multiracing.action_for`).
"""

from __future__ import annotations

import math

import numpy as np

from envs.controllers import ScriptedController
from envs.multiracing import multiracing as mr

PURSUIT_POINT = 0  # index into LOOKAHEAD: steer at the centre line 8 m ahead
CORNER_POINT = 2  # ... and slow down for the bend 32 m ahead
LATERAL_ACCEL = 0.8 * mr.GRIP * mr.GRAVITY  # m/s^2 the driver dares in bends
MIN_SPEED, MAX_SPEED = 7.0, 26.0  # m/s
CROSS_TRACK_GAIN = 1.0  # 1/s, how hard the driver pulls back towards the centre line
SPEED_GAIN = 0.25  # gas per m/s below the wanted speed


class HeuristicDriver(ScriptedController):
    def __init__(self, observation_space, action_space):
        shape = observation_space.shape
        if len(shape) != 1 or shape[0] < mr.VECTOR_BASE or (shape[0] - mr.VECTOR_BASE) % 4:
            raise ValueError("the heuristic driver needs vector observations (obs_type='vector')")
        super().__init__(observation_space, action_space)

    def act(self, observation):
        o = np.asarray(observation, dtype=np.float64)
        base = len(mr.RAY_ANGLES)
        speed = o[base] * mr.SPEED_SCALE
        bearings = o[base + 5 : base + 5 + len(mr.LOOKAHEAD)] * math.pi
        alpha, distance = bearings[PURSUIT_POINT], mr.LOOKAHEAD[PURSUIT_POINT]
        wheel = math.atan2(2 * mr.WHEELBASE * math.sin(alpha), distance)
        offset = o[base + 4] * mr.TRACK_WIDTH / 2  # m left of the centre line
        wheel -= math.atan2(CROSS_TRACK_GAIN * offset, speed + 1.0)  # pull back to the line (Stanley)
        steer = float(np.clip(wheel / mr.MAX_STEER, -1, 1))
        # Curvature of the arc through the far point; the bend sets the speed.
        bend = max(abs(2 * math.sin(b) / d) for b, d in zip(bearings, mr.LOOKAHEAD))
        wanted = float(np.clip(math.sqrt(LATERAL_ACCEL / max(bend, 1e-6)), MIN_SPEED, MAX_SPEED))
        error = wanted - speed
        gas = float(np.clip(SPEED_GAIN * error, 0, 1))
        brake = float(np.clip(-SPEED_GAIN * error, 0, 1)) if error < -1.0 else 0.0
        return mr.action_for(steer, gas, brake)  # the env's symmetric action layout
