"""Turn player names from the command line into tournament players for a replay.

A player is a scripted name (``heuristic``, ``random``, ``noop``) or a
checkpoint ``runs/NAME[@STEP][:SIDE]`` (the run's last checkpoint and its
learning side by default).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pettingzoo import ParallelEnv

from envs.registry import EnvEntry
from selfplay.errors import UsageError
from selfplay.paradigms import check_scripted
from selfplay.run import Player, PolicyRecord, RunRecord, checkpoint_player, split_side


def is_checkpoint(name: str) -> bool:
    return "/" in name or "@" in name or Path(split_side(name)[0]).is_dir()


def checkpoint_options(entry: EnvEntry, names: list[str]) -> dict[str, Any]:
    """The game options the checkpoints among ``names`` were trained with (e.g. pixel observations).

    A solo racing car's ``obs_cars`` layout is dropped (the replay sets the
    number of cars); runs that disagree on an option are a UsageError.
    """
    options: dict[str, Any] = {}
    for name in names:
        if name in entry.scripted or not is_checkpoint(name):
            continue
        (player,) = checkpoint_player(name)
        run_options = RunRecord.load(player.run).env_options
        run_options.pop("obs_cars", None)
        for key, value in run_options.items():
            if options.setdefault(key, value) != value:
                raise UsageError(f"the checkpoints disagree on the game option {key}: {options[key]!r} vs {value!r}")
    return options


def resolve_player(entry: EnvEntry, env: ParallelEnv, name: str, side: str) -> tuple[Player, dict[str, PolicyRecord]]:
    """The player ``name`` for ``side`` of this game, and its run's policy records ({} if scripted).

    UsageError for an unknown name, a checkpoint of another env, or one whose
    policies observe a different shape than this game gives.
    """
    if name in entry.scripted:
        check_scripted(entry, env, name)
        return Player(id=name, scripted=name), {}
    if not is_checkpoint(name):
        raise UsageError(
            f"unknown player {name!r} for env {entry.name}; valid: {', '.join(sorted(entry.scripted))} "
            "or a checkpoint RUN[@STEP][:SIDE]"
        )
    (player,) = checkpoint_player(name)
    info = RunRecord.load(player.run)
    if info.env != entry.name:
        raise UsageError(f"{name} is a {info.env} checkpoint; this game is {entry.name}")
    for seat in entry.teams(env)[side]:
        r = entry.role(seat)
        if r not in player.policies:
            raise UsageError(f"{name} has no {r} policy (it has {', '.join(player.policies)})")
        shape = info.policies[player.policies[r]].observation_space["shape"]
        if tuple(shape) != env.observation_space(seat).shape:
            raise UsageError(
                f"{name}: its {r} observes shape {tuple(shape)}, this game gives {env.observation_space(seat).shape}"
            )
    return player, info.policies
