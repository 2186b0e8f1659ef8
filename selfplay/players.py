"""Turn player names (the command line's, a mixture's members) into players checked against a game.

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
    """Whether a player name is a checkpoint ``RUN[@STEP][:SIDE]`` rather than a scripted player's name.

    :param name: a player name; a checkpoint has a ``/`` or ``@`` in it, or names an existing run folder
    """
    return "/" in name or "@" in name or Path(split_side(name)[0]).is_dir()


def checkpoint_options(entry: EnvEntry, names: list[str]) -> dict[str, Any]:
    """The game options the checkpoints among ``names`` were trained with (e.g. pixel observations).

    Training-only options are dropped (:meth:`envs.registry.EnvEntry.rated_options`: the replay plays the
    game itself).

    :param entry: the game's registry entry
    :param names: player names; scripted players among them are skipped
    :return: option -> value, {} when no checkpoint is named
    :raises UsageError: two runs trained with different values of an option
    """
    options: dict[str, Any] = {}
    for name in names:
        if name in entry.scripted or not is_checkpoint(name):
            continue
        (player,) = checkpoint_player(name)
        run_options = entry.rated_options(RunRecord.load(player.run).env_options)
        for key, value in run_options.items():
            if options.setdefault(key, value) != value:
                raise UsageError(f"the checkpoints disagree on the game option {key}: {options[key]!r} vs {value!r}")
    return options


def resolve_player(
    entry: EnvEntry,
    env: ParallelEnv,
    name: str,
    seats: list[str] | None = None,
    what: str = "player",
    also: tuple[str, ...] = (),
) -> tuple[Player, dict[str, PolicyRecord]]:
    """The player ``name`` checked against this game, and its run's policy records ({} if scripted).

    :param entry: the game's registry entry.
    :param env: a game made with the options it will play under (its seats' spaces are checked).
    :param name: a scripted player of the game or a checkpoint ``RUN[@STEP][:SIDE]``.
    :param seats: the seats it will take (default: every seat, for a player that may take either side).
    :param what: what the caller calls it in an error (``player``, ``mixture member``).
    :param also: other names the caller accepts, listed as valid in the error for an unknown name.
    :raises UsageError: an unknown name, a checkpoint of another game, or one that lacks a policy for a role of
        ``seats`` or whose policies observe another shape than this game gives.
    """
    if name in entry.scripted:
        check_scripted(entry, env, name)
        return Player(id=name, scripted=name), {}
    if not is_checkpoint(name):
        valid = ", ".join([*also, *sorted(entry.scripted)])
        raise UsageError(
            f"unknown {what} {name!r} for env {entry.name}; valid: {valid} or a checkpoint RUN[@STEP][:SIDE]"
        )
    (player,) = checkpoint_player(name)
    info = RunRecord.load(player.run)
    if info.env != entry.name:
        raise UsageError(f"{what} {name} is a {info.env} checkpoint; this game is {entry.name}")
    if info.env_id != entry.env_id:
        raise UsageError(f"{what} {name} is a {info.env_id} checkpoint; this game is {entry.env_id}")
    for seat in seats if seats is not None else env.possible_agents:
        role = entry.role(seat)
        if role not in player.policies:
            raise UsageError(f"{what} {name} has no {role} policy (it has {', '.join(player.policies)})")
        shape, given = (
            tuple(info.policies[player.policies[role]].observation_space["shape"]),
            env.observation_space(seat).shape,
        )
        if shape != given:
            raise UsageError(f"{what} {name}: its {role} observes shape {shape}, this game gives {given}")
    return player, info.policies
