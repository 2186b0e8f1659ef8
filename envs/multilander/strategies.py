"""Scripted lander team strategies besides the heuristic: distinct ways to play, for mixtures of opponents.

Seed 000 (LOSI) trains against a mixture of opponent strategies and seed 004
charges frozen-opponent training with "strategy brittleness"; both need
opponents that play the game differently, not one controller with noise. Each
strategy is a team (descender and attacker); like the heuristic, it reads the
side-canonical observation, so it plays either colour.

- ``rammer``: the heuristic descender; the attacker flies at the opposing
  descender's predicted position at full thrust and never fires: it wins by
  collisions (a hull hit is a crash).
- ``sniper``: the heuristic descender; the attacker holds a station 6 m beside
  its target, about level with it, and fires only from range, never closing in.
- ``camper``: the team takes the pad. The attacker (faster, it arrives first)
  lands on the pad's far half and sits there, engines off, never firing; the
  descender lands beside it. An opposing descender finds little room to land.

``tests/envs/test_multilander_strategies.py`` checks that every strategy plays
differently from every other (where its attacker flies, how it acts).
"""

from __future__ import annotations

import math

from envs.controllers import ScriptedController
from envs.multilander import multilander as ml
from envs.multilander.heuristic import (
    HeuristicAttacker,
    HeuristicDescender,
    aim,
    attacker_blocks,
    fly_to,
    land_at,
    physical,
)

RAM_LEAD = 0.3  # s, the rammer aims where the target will be this far ahead
RAM_SPEED = 1.6  # the rammer's speed plan relative to the descender's
SNIPER_STANDOFF = 6.0  # m, the sniper's station beside the target ...
SNIPER_HEIGHT = 1.0  # m, ... and above it (level enough to aim: MAX_AIM_BEARING)
SNIPER_MIN_RANGE = 4.0  # m, closer than this the sniper flies back to its station instead of shooting
SNIPER_MAX_RANGE = 14.0  # m, the farthest it shoots from (a projectile flies about 18 m)
CAMP_X = 1.3  # m from the pad centre: the camper's attacker on the opponent's half, its descender on its own


class RammerAttacker(ScriptedController):
    """Flies at the opposing descender's position ``RAM_LEAD`` s ahead, at full speed; never fires."""

    def act(self, observation):
        """Fly at where the opposing descender will be ``RAM_LEAD`` s from now, at full speed.

        :param observation: the attacker's side-canonical observation
        """
        own, target = attacker_blocks(observation)
        tx, ty, tvx, tvy, *_ = physical(target)
        return fly_to(own, (tx + RAM_LEAD * tvx, ty + RAM_LEAD * tvy), hover=False, speed=RAM_SPEED)


class SniperAttacker(ScriptedController):
    """Holds a station ``SNIPER_STANDOFF`` m beside and ``SNIPER_HEIGHT`` m above the target; fires from range."""

    def act(self, observation):
        """Hold the station beside and above the target; fire when the nose is on it.

        :param observation: the attacker's side-canonical observation
        """
        own, target = attacker_blocks(observation)
        shot = aim(own, target, SNIPER_MAX_RANGE, SNIPER_MIN_RANGE)
        if shot is not None:
            return shot
        x, *_ = physical(own)
        tx, ty, *_ = physical(target)
        side = math.copysign(SNIPER_STANDOFF, x - tx) if x != tx else -SNIPER_STANDOFF  # stay on its own side
        return fly_to(own, (tx + side, ty + SNIPER_HEIGHT), hover=False)


class CamperAttacker(ScriptedController):
    """Lands on the opponent's half of the pad (``CAMP_X`` m right of its centre, canonically) and sits there."""

    def act(self, observation):
        """Land on the opponent's half of the pad and stay there.

        :param observation: the attacker's side-canonical observation
        """
        own, _ = attacker_blocks(observation)
        return land_at(own, CAMP_X)


class CamperDescender(ScriptedController):
    """Lands on its own half of the pad (``CAMP_X`` m left of its centre), beside its team's attacker."""

    def act(self, observation):
        """Land on its own half of the pad and stay there.

        :param observation: the descender's side-canonical observation
        """
        return land_at(observation[: ml.BLOCK], -CAMP_X)


STRATEGIES: dict[str, tuple[type[ScriptedController], type[ScriptedController]]] = {
    "heuristic": (HeuristicDescender, HeuristicAttacker),
    "rammer": (HeuristicDescender, RammerAttacker),
    "sniper": (HeuristicDescender, SniperAttacker),
    "camper": (CamperDescender, CamperAttacker),
}
"""Team strategy name -> (descender controller, attacker controller); the game's scripted teams besides random
and noop."""
