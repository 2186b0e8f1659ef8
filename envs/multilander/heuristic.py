"""Scripted multilander controllers: the baselines and the proof the physics is controllable.

Both read the side-canonical observation (own descender block first), so they
play either colour unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from envs.controllers import ScriptedController
from envs.multilander import multilander as ml

# Tuned on seeded episodes; tests/envs/test_multilander_heuristic.py checks the landing rate.
BRAKE_X = 3.5  # m/s^2, horizontal deceleration the speed plan assumes: v_wanted = sqrt(2 B d)
BRAKE_Y = 6.0  # m/s^2, the same for altitude
APPROACH_GAIN = 1.5  # 1/s, near the target the wanted speed is this times the distance
MAX_SPEED_X = 11.0  # m/s
MAX_SPEED_Y = 7.0  # m/s
SPEED_GAIN = 2.5  # 1/s, wanted acceleration = gain * (wanted - actual velocity)
GLIDE_SLOPE = 0.35  # m of altitude kept above the target per m of horizontal distance
SINK_ALARM = 15.0  # m/s^2: wanting more upward acceleration than this, the main engine overrides steering
TOUCHDOWN_DEPTH = 0.4  # m, aim this far below the landed height so the legs really touch
MAX_TILT = 0.7  # rad, steepest bank the controller commands
ANGLE_GAIN = 10.0  # 1/s^2, attitude PD on the bank error
SPIN_GAIN = 3.0  # 1/s
TURN_DEADBAND = 0.6  # rad/s^2, attitude demands below this leave the main engine in charge
FIRE_CONE = 0.12  # rad, the attacker fires when its nose is this close to the target
AIM_RANGE = 9.0  # m, the attacker aims and shoots at targets closer than this
MAX_AIM_BEARING = 1.9  # rad, ... and no further below its horizon than this
MAX_AIM_FALL = 5.0  # m/s, ... unless it is falling faster: then it flies first
STANDOFF = 2.5  # m, the attacker's station beside the target
ATTACKER_SPEED = 1.0  # the attacker's speed plan relative to the descender's


def _planned_speed(distance: float, brake: float, vmax: float) -> float:
    """Speed towards a target ``distance`` m away that can still stop in time."""
    d = abs(distance)
    return math.copysign(min(vmax, math.sqrt(2.0 * brake * d), APPROACH_GAIN * d), distance)


def physical(block: np.ndarray) -> tuple[float, ...]:
    """One normalized lander block -> (x m, y m above landed-on-pad, vx m/s, vy m/s, angle, omega rad/s).

    :param block: one lander's ``BLOCK`` floats of an observation (the first six are read)
    """
    x, y, vx, vy, angle, omega = (float(v) for v in block[:6])
    return (x * ml.X_SCALE, y * ml.Y_SCALE, vx / ml.VX_SCALE, vy / ml.VY_SCALE, angle, omega / ml.OMEGA_SCALE)


def fly_to(block: np.ndarray, target: tuple[float, float], hover: bool, speed: float = 1.0) -> int:
    """Fly towards ``target`` (m, relative to the landed-on-pad point) with one binary engine per step.

    A speed plan that can still brake in time gives the wanted acceleration;
    its direction sets the bank angle. Attitude errors fire the side engines,
    otherwise the main engine fires whenever more than gravity is wanted
    (bang-bang, which averages out at the 25 Hz of the default frame skip);
    falling far faster than planned, it brakes before it steers.

    :param block: the flying lander's block of its side-canonical observation
    :param target: ``(x, y)`` in m: x from the pad centre, y above the hull's height when landed on the pad
    :param hover: keep a glide slope above the target and aim slightly below it, for landing
    :param speed: scales the speed plan's braking and top speeds (the attacker's stronger engine affords more)
    :return: ``ml.NOOP``, ``ml.LEFT``, ``ml.MAIN`` or ``ml.RIGHT``
    """
    x, y, vx, vy, angle, omega = physical(block)
    dx = target[0] - x
    dy = target[1] - y
    if hover:
        dy += GLIDE_SLOPE * abs(dx) - TOUCHDOWN_DEPTH * (abs(dx) < 1.5)
    ax = SPEED_GAIN * (_planned_speed(dx, speed * BRAKE_X, speed * MAX_SPEED_X) - vx)
    ay = SPEED_GAIN * (_planned_speed(dy, speed * BRAKE_Y, speed * MAX_SPEED_Y) - vy)
    tilt = float(np.clip(math.atan2(-ax, max(ay + ml.GRAVITY, 1.0)), -MAX_TILT, MAX_TILT))
    turn = ANGLE_GAIN * (tilt - angle) - SPIN_GAIN * omega
    wants_main = ay > 0.0 and abs(angle) < 1.2
    if ay > SINK_ALARM and abs(angle) < MAX_TILT + 0.1:  # falling far too fast: brake before steering
        return ml.MAIN
    if abs(turn) > TURN_DEADBAND and not (wants_main and abs(turn) < 3 * TURN_DEADBAND):
        return ml.LEFT if turn > 0 else ml.RIGHT
    return ml.MAIN if wants_main else ml.NOOP


class HeuristicDescender(ScriptedController):
    """Flies to the pad along a glide slope and settles with its legs down."""

    def act(self, observation):
        """Fly down the glide slope onto the pad's centre; engines off once both legs are on it.

        :param observation: the descender's side-canonical observation (its own block first)
        """
        return land_at(observation[: ml.BLOCK], 0.0)


def land_at(block: np.ndarray, x: float) -> int:
    """Land at ``x`` m from the pad centre along the glide slope; once both legs are on the pad, engines off.

    :param block: the landing lander's block of its side-canonical observation
    :param x: m from the pad centre, side-canonical: negative is the lander's own half (its spawn side)
    :return: an action of the descender's (no ``FIRE``)
    """
    if block[6] and block[7] and abs(block[0]) * ml.X_SCALE < ml.HELIPAD_HALF_W:
        return ml.NOOP
    return fly_to(block, (x, 0.0), hover=True)


class HeuristicAttacker(ScriptedController):
    """Closes in on the opponent descender from the side, turns its nose at it and fires.

    Out of range it flies to a station ``STANDOFF`` m beside the target (and
    rams it on the way if their paths cross); in range it swings its nose
    onto the target with the side engines and fires when aligned.
    """

    def act(self, observation):
        """Out of range, fly to the station beside the target; in range, turn the nose onto it and fire when aligned.

        :param observation: the attacker's side-canonical observation
        """
        own, target = attacker_blocks(observation)
        shot = aim(own, target, AIM_RANGE)
        if shot is not None:
            return shot
        x, _, *_ = physical(own)
        tx, ty, *_ = physical(target)
        station = (tx - math.copysign(STANDOFF, tx - x), ty + 0.5)
        return fly_to(own, station, hover=False, speed=ATTACKER_SPEED)


def attacker_blocks(observation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An attacker's own block and its target's (the opposing descender) in its side-canonical observation.

    :param observation: the attacker's observation (own descender, own attacker, opponent descender, ...)
    """
    return observation[ml.BLOCK : 2 * ml.BLOCK], observation[2 * ml.BLOCK : 3 * ml.BLOCK]


def aim(own: np.ndarray, target: np.ndarray, max_range: float, min_range: float = 0.0) -> int | None:
    """Swing the nose onto ``target`` with the side engines and fire when aligned, if it is between ``min_range``
    and ``max_range`` m away, not too far below the horizon, and the attacker is not falling fast; else None.

    :param own: the attacker's block of its side-canonical observation
    :param target: the target's block of the same observation
    :param max_range: m, hull to hull; targets this far or farther are out of range
    :param min_range: m; nearer targets are out of range too
    :return: ``ml.FIRE``, ``ml.LEFT`` or ``ml.RIGHT``; None: out of reach, fly instead
    """
    x, y, vx, vy, angle, omega = physical(own)
    tx, ty, *_ = physical(target)
    dx, dy = tx - x, ty - y
    bearing = math.atan2(dx, dy)  # of the target, from straight up, clockwise positive
    if not (min_range <= math.hypot(dx, dy) < max_range and abs(bearing) < MAX_AIM_BEARING and vy > -MAX_AIM_FALL):
        return None
    error = (bearing + angle + math.pi) % (2 * math.pi) - math.pi  # nose bearing is -angle
    if abs(error) < FIRE_CONE:
        return ml.FIRE
    turn = ANGLE_GAIN * (-bearing - angle) - SPIN_GAIN * omega
    return ml.LEFT if turn > 0 else ml.RIGHT
