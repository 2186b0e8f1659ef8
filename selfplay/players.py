"""Turn player names from the command line into controllers for one side of a game."""

from __future__ import annotations

import numpy as np
from pettingzoo import ParallelEnv

from envs.controllers import Controller
from envs.registry import EnvEntry
from selfplay.errors import UsageError


def scripted_player(
    entry: EnvEntry, env: ParallelEnv, name: str, side: str, rng: np.random.Generator
) -> dict[str, Controller]:
    """Controllers for every seat of ``side`` driven by the scripted player ``name``."""
    if name not in entry.scripted:
        raise UsageError(f"unknown player {name!r} for env {entry.name}; valid: {', '.join(sorted(entry.scripted))}")
    factory = entry.scripted[name]
    return {
        agent: factory(agent, env.observation_space(agent), env.action_space(agent), rng)
        for agent in entry.teams(env)[side]
    }
