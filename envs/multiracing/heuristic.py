"""Scripted racing drivers: pure pursuit along the centre line with speed control, in driving styles.

They read the vector observation only (pure pursuit needs the centre line's
bearing ahead, which the vector observation carries), so they play any car.
They decide steering, gas and brake and emit them in the env's symmetric
action layout (:func:`envs.multiracing.multiracing.action_for`).

The styles (``STYLES``), distinct opponents for mixtures of strategies:

- ``heuristic``: the baseline, fast through bends at 0.8 of the grip.
- ``cautious``: slow and safe, 0.45 of the grip and at most 15 m/s.
- ``aggressive``: to the limit, the full grip, up to 34 m/s, braking late.
- ``blocker``: the heuristic's pace, but with a rival close behind it moves
  onto the rival's line (holding the racing line ahead of it) and keeps its
  speed down so the rival stays behind.

``tests/envs/test_multiracing_styles.py`` checks that they drive differently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.controllers import ScriptedController
from envs.multiracing import multiracing as mr

PURSUIT_POINT = 0  # index into LOOKAHEAD: steer at the centre line 8 m ahead
CORNER_POINT = 2  # ... and slow down for the bend 32 m ahead
LATERAL_ACCEL = 0.8 * mr.GRIP * mr.GRAVITY  # m/s^2 the driver dares in bends
MIN_SPEED, MAX_SPEED = 7.0, 26.0  # m/s
CROSS_TRACK_GAIN = 1.0  # 1/s, how hard the driver pulls back towards the centre line
SPEED_GAIN = 0.25  # gas per m/s below the wanted speed
BLOCK_RANGE = 25.0  # m, a rival closer than this behind is blocked
BLOCK_MARGIN = 1.5  # m, the blocker stays this far inside the road edge


@dataclass(frozen=True)
class Style:
    """How a heuristic driver drives: the grip it dares in bends, its top speed, when it brakes, and whether it
    blocks."""

    lateral_accel: float = LATERAL_ACCEL
    """m/s^2 the driver dares in bends."""
    max_speed: float = MAX_SPEED
    """m/s."""
    brake_margin: float = 1.0
    """m/s above the wanted speed before it brakes."""
    blocks: bool = False
    """Moves onto the line of a rival close behind, at most ``max_speed``."""


STYLES = {
    "heuristic": Style(),
    "cautious": Style(lateral_accel=0.45 * mr.GRIP * mr.GRAVITY, max_speed=15.0),
    "aggressive": Style(lateral_accel=mr.GRIP * mr.GRAVITY, max_speed=34.0, brake_margin=4.0),
    "blocker": Style(max_speed=20.0, blocks=True),
}


class HeuristicDriver(ScriptedController):
    """Follows the track's centre line at the fastest speed its style dares for the bends ahead (the ``heuristic``,
    ``cautious``, ``aggressive`` and ``blocker`` drivers).

    :param observation_space: the car's observation space, which must be a vector one (``obs_type="vector"``);
        ValueError otherwise
    :param action_space: the car's action space
    :param style: how it drives, e.g. one of ``STYLES``
    """

    def __init__(self, observation_space, action_space, style: Style = STYLES["heuristic"]):
        shape = observation_space.shape
        if len(shape) != 1 or shape[0] < mr.VECTOR_BASE or (shape[0] - mr.VECTOR_BASE) % 4:
            raise ValueError("the scripted drivers need vector observations (obs_type='vector')")
        super().__init__(observation_space, action_space)
        self.style = style

    def act(self, observation):
        """Pure pursuit of a point ahead on the centre line, pulled onto its line (the centre, or a blocked rival's);
        gas up to the speed the sharpest bend ahead allows the style, brake when well above it.

        :param observation: the car's vector observation
        """
        o = np.asarray(observation, dtype=np.float64)
        base, style = len(mr.RAY_ANGLES), self.style
        speed = o[base] * mr.SPEED_SCALE
        bearings = o[base + 5 : base + 5 + len(mr.LOOKAHEAD)] * math.pi
        alpha, distance = bearings[PURSUIT_POINT], mr.LOOKAHEAD[PURSUIT_POINT]
        wheel = math.atan2(2 * mr.WHEELBASE * math.sin(alpha), distance)
        offset = o[base + 4] * mr.TRACK_WIDTH / 2  # m left of the centre line
        line = self._blocking_line(o, offset) if style.blocks else 0.0
        wheel -= math.atan2(CROSS_TRACK_GAIN * (offset - line), speed + 1.0)  # pull onto the line (Stanley)
        steer = float(np.clip(wheel / mr.MAX_STEER, -1, 1))
        # Curvature of the arc through the far point; the bend sets the speed.
        bend = max(abs(2 * math.sin(b) / d) for b, d in zip(bearings, mr.LOOKAHEAD))
        wanted = float(np.clip(math.sqrt(style.lateral_accel / max(bend, 1e-6)), MIN_SPEED, style.max_speed))
        error = wanted - speed
        gas = float(np.clip(SPEED_GAIN * error, 0, 1))
        brake = float(np.clip(-SPEED_GAIN * error, 0, 1)) if error < -style.brake_margin else 0.0
        return mr.action_for(steer, gas, brake)  # the env's symmetric action layout

    @staticmethod
    def _blocking_line(o: np.ndarray, offset: float) -> float:
        """The offset (m left of the centre line) of the closest rival less than ``BLOCK_RANGE`` behind, inside the
        road; the centre line (0) when none is."""
        rivals = o[mr.VECTOR_BASE :].reshape(-1, 4)[:, :2] * mr.REL_POS_SCALE  # (ahead, left) in the car's frame
        behind = [(-ahead, left) for ahead, left in rivals if -BLOCK_RANGE < ahead < 0]
        if not behind:
            return 0.0
        _, left = min(behind)
        edge = mr.TRACK_WIDTH / 2 - BLOCK_MARGIN
        return float(np.clip(offset + left, -edge, edge))
