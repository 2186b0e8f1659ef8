"""The games selfplay knows, by the short names the CLI uses (``lander``, ``racing``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from envs.controllers import Controller, NoopController, RandomController

ControllerFactory = Callable[[str, spaces.Space, spaces.Space, np.random.Generator], Controller]
"""Builds a scripted controller for one agent: ``(agent, obs_space, action_space, rng)``."""


@dataclass(frozen=True)
class EnvEntry:
    name: str
    """Short name used on the command line."""
    env_id: str
    """Versioned module name, e.g. ``multilander_v0``: a checkpoint records it."""
    make: Callable[..., ParallelEnv]
    """``make(render_mode=None, **options)`` -> the ParallelEnv."""
    teams: Callable[[ParallelEnv], dict[str, tuple[str, ...]]]
    """Seats grouped by side: a player drives one side (a lander team, a racing car)."""
    scripted: dict[str, ControllerFactory]
    """Scripted players by name."""
    players_option: str | None = None
    """Constructor option set to the number of players (racing: num_cars), if the game has one."""
    draw_band: Callable[[ParallelEnv], float] = lambda env: 0.0
    """A game of this env is a draw when its first side's episode return is within +-this (lander: net)."""
    state: Callable[[ParallelEnv, dict], dict[str, np.ndarray]] = lambda env, infos: {}
    """The state a report records after every step: column -> one value per seat, in ``possible_agents`` order."""
    failures: dict[str, str] = field(default_factory=dict)
    """Boolean state columns that mark a failed game when true at any step, with what they mean
    (a report warns when a player's games mostly fail this way)."""
    goals: dict[str, str] = field(default_factory=dict)
    """Boolean state columns that mark the task done, with what they mean (a report warns when never reached)."""


def _noop(agent, obs_space, act_space, rng):
    return NoopController(obs_space, act_space)


def _random(agent, obs_space, act_space, rng):
    return RandomController(obs_space, act_space, rng)


def _lander_heuristic(agent, obs_space, act_space, rng):
    from envs.multilander.heuristic import HeuristicAttacker, HeuristicDescender

    cls = HeuristicAttacker if agent.endswith("attacker") else HeuristicDescender
    return cls(obs_space, act_space)


def _lander() -> EnvEntry:
    from envs import multilander_v0

    return EnvEntry(
        name="lander",
        env_id="multilander_v0",
        make=multilander_v0.parallel_env,
        teams=lambda env: {
            team: tuple(a for a in env.possible_agents if a.startswith(team)) for team in ("red", "blue")
        },
        scripted={"heuristic": _lander_heuristic, "random": _random, "noop": _noop},
        draw_band=lambda env: env.unwrapped.draw_band,
        state=lambda env, infos: {"out_of_bounds": np.array(env.unwrapped.out_of_bounds()),
                                  "crashed": np.array(env.unwrapped.crashed)},
        failures={"out_of_bounds": "left the arena"},  # not crashes: attacked, even the heuristic crashes in 9 of 10
    )


def _racing_noop(agent, obs_space, act_space, rng):
    from envs.multiracing.multiracing import NOOP_ACTION

    return NoopController(obs_space, act_space, NOOP_ACTION)  # no gas, no brake: not the zero action


def _racing_heuristic(agent, obs_space, act_space, rng):
    from envs.multiracing.heuristic import HeuristicDriver

    return HeuristicDriver(obs_space, act_space)


def _racing() -> EnvEntry:
    from envs import multiracing_v0
    from envs.multiracing.multiracing import report_state

    return EnvEntry(
        name="racing",
        env_id="multiracing_v0",
        make=multiracing_v0.parallel_env,
        teams=lambda env: {a: (a,) for a in env.possible_agents},
        scripted={"heuristic": _racing_heuristic, "random": _random, "noop": _racing_noop},
        players_option="num_cars",
        state=report_state,
        goals={"finished": "completed a lap"},
    )


_ENTRIES: dict[str, Callable[[], EnvEntry]] = {"lander": _lander, "racing": _racing}


def env_names() -> list[str]:
    return sorted(_ENTRIES)


def get_env(name: str) -> EnvEntry:
    """The registry entry for ``name``; ``ValueError`` listing the valid names otherwise."""
    if name not in _ENTRIES:
        raise ValueError(f"unknown env {name!r}; valid: {', '.join(env_names())}")
    return _ENTRIES[name]()
