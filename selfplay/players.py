"""Turn player names from the command line into controllers for one side of a game.

A player is a scripted name (``heuristic``, ``random``, ``noop``) or a
checkpoint ``runs/NAME[@STEP][:SIDE]`` (the run's last checkpoint and its
learning side by default).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pettingzoo import ParallelEnv

from envs.controllers import Controller
from envs.registry import EnvEntry
from selfplay.errors import UsageError
from selfplay.paradigms import role


def is_checkpoint(name: str) -> bool:
    return "/" in name or "@" in name or Path(name.rsplit(":", 1)[0].split("@")[0]).is_dir()


def scripted_player(
    entry: EnvEntry, env: ParallelEnv, name: str, side: str, rng: np.random.Generator
) -> dict[str, Controller]:
    """Controllers for every seat of ``side`` driven by the scripted player ``name``."""
    if name not in entry.scripted:
        raise UsageError(
            f"unknown player {name!r} for env {entry.name}; valid: {', '.join(sorted(entry.scripted))} "
            "or a checkpoint RUN[@STEP][:SIDE]"
        )
    factory = entry.scripted[name]
    return {
        agent: factory(agent, env.observation_space(agent), env.action_space(agent), rng)
        for agent in entry.teams(env)[side]
    }


def checkpoint_controllers(entry: EnvEntry, env: ParallelEnv, ref: str, side: str) -> dict[str, Controller]:
    """Controllers for every seat of ``side`` from the checkpoint ``ref`` (loaded without unpickling)."""
    from selfplay.run import read_run
    from tournaments.checkpoints import load_policy
    from tournaments.players import checkpoint_player

    (player,) = checkpoint_player(ref)
    info = read_run(Path(player.run))
    if info["env"] != entry.name:
        raise UsageError(f"{ref} is a {info['env']} checkpoint; this game is {entry.name}")
    controllers = {}
    for seat in entry.teams(env)[side]:
        r = role(seat)
        if r not in player.policies:
            raise UsageError(f"{ref} has no {r} policy (it has {', '.join(player.policies)})")
        policy = load_policy(player.zip_for(r), info["policies"][player.policies[r]])
        if policy.observation_space.shape != env.observation_space(seat).shape:
            raise UsageError(f"{ref}: its {r} observes shape {policy.observation_space.shape}, "
                             f"this game gives {env.observation_space(seat).shape}")
        controllers[seat] = policy
    return controllers


def side_player(entry: EnvEntry, env: ParallelEnv, name: str, side: str, rng: np.random.Generator) -> dict[str, Controller]:
    """A scripted player or a checkpoint for ``side``."""
    if name in entry.scripted or not is_checkpoint(name):
        return scripted_player(entry, env, name, side, rng)
    return checkpoint_controllers(entry, env, name, side)
