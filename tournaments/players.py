"""A tournament's players: every checkpoint of the runs given, checked to play one game (the :class:`Player`
record itself is :mod:`selfplay.run`'s)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from selfplay.errors import UsageError
from selfplay.run import Player, PolicyRecord, RunRecord, checkpoint_steps, league_dir, member_names, member_player


@dataclass(frozen=True)
class RunSet:
    """What the runs that play one tournament (or one report's games) share, read from their run.json files."""

    env: str
    """The game's registry name."""
    env_id: str
    env_options: dict[str, Any]
    """The first run's env options (training variants included; :func:`tournaments.tournament.game_options`
    turns them into the options of rated games)."""
    roles: dict[str, tuple[dict, dict]]
    """role -> (observation space, action space) signatures, the same in every run."""
    first_run: str
    records: dict[str, dict[str, PolicyRecord]]
    """run folder -> policy -> its record: what :class:`tournaments.matches.PolicyCache` loads checkpoints by."""


def _run_facts(info: RunRecord, run_dir: Path) -> RunSet:
    roles: dict[str, Any] = {}
    for record in info.policies.values():
        roles.setdefault(record.role, (record.observation_space, record.action_space))
    return RunSet(info.env, info.env_id, info.env_options, roles, str(run_dir), {str(run_dir): info.policies})


def expand_runs(
    run_dirs: list[Path], checkpoints: str = "last", learning_only: bool = False
) -> tuple[list[Player], RunSet]:
    """Players of every run and what the runs share.

    :param run_dirs: run folders; they must share env id and, role by role, observation and action spaces.
    :param checkpoints: last, all or STEP,STEP,...; ``members``: the last checkpoint and, of a league run, every
        frozen member (:func:`league_members`)
    :param learning_only: only the sides that learned, not a frozen opponent (FOT's frozen team).
    :return: the players (checkpoint by checkpoint, side by side) and the :class:`RunSet`.
    """
    if not run_dirs:
        raise UsageError("no runs given (an empty glob?)")
    check_distinct(run_dirs)
    players: list[Player] = []
    reference: RunSet | None = None
    records: dict[str, dict[str, PolicyRecord]] = {}
    for run_dir in run_dirs:
        info = RunRecord.load(run_dir)
        steps = checkpoint_steps(run_dir)
        if not steps:
            raise UsageError(f"{run_dir} has no checkpoints")
        if checkpoints in ("last", "members"):
            chosen = [steps[-1]]
        elif checkpoints == "all":
            chosen = steps
        else:
            try:
                chosen = sorted({int(s) for s in checkpoints.split(",") if s.strip()})
            except ValueError:
                raise UsageError(
                    f"--checkpoints must be last, all, members or STEP,STEP,...; got {checkpoints!r}"
                ) from None
            missing = [s for s in chosen if s not in steps]
            if missing:
                raise UsageError(f"{run_dir} has no checkpoint at {missing}; it has {steps}")
        facts = _run_facts(info, run_dir)
        if reference is None:
            reference = facts
        else:
            _check_compatible(reference, facts, run_dir)
        records |= facts.records
        sides = info.learning_sides() if learning_only else list(info.players)
        players += [Player.of_checkpoint(run_dir, info, step, side) for step in chosen for side in sides]
        if checkpoints == "members":
            players += league_members(run_dir)
    if checkpoints == "members" and not any(member_names(run_dir) for run_dir in run_dirs):
        names = ", ".join(f"{r} ({RunRecord.load(r).paradigm})" for r in run_dirs)
        raise UsageError(
            f"--checkpoints members rates a league's frozen members, and no run given is a league: {names}"
        )
    assert reference is not None
    return players, dataclasses.replace(reference, records=records)


def league_members(run_dir: Path) -> list[Player]:
    """Every frozen member of a league run (``RUN/league/PLAYER@STEP``), by player and step; none for another run.

    :param run_dir: a run folder
    """
    found = (member_player(str(league_dir(run_dir) / name)) for name in member_names(run_dir))
    return [player for player in found if player is not None]


def check_distinct(run_dirs: list[Path]) -> None:
    """UsageError if a run is given twice (a player never plays itself) or two runs share a folder name
    (their players' ids would clash).

    :param run_dirs: run folders (paths or strings); a run is the same run whichever path names it
    """
    seen: dict[Path, Path] = {}
    names: dict[str, Path] = {}
    for run_dir in map(Path, run_dirs):
        where = run_dir.resolve()
        if where in seen:
            raise UsageError(
                f"run {run_dir} is given twice (as {seen[where]} and {run_dir}); a player never plays itself"
            )
        if run_dir.name in names:
            raise UsageError(
                f"runs {names[run_dir.name]} and {run_dir} share the folder name {run_dir.name!r}; "
                "players are named after it, so rename one"
            )
        seen[where], names[run_dir.name] = run_dir, run_dir


def _check_compatible(ref: RunSet, facts: RunSet, run_dir: Path) -> None:
    if facts.env_id != ref.env_id:
        raise UsageError(
            f"{run_dir} is a {facts.env_id} run, {ref.first_run} is {ref.env_id}: cannot play them together"
        )
    for role, sig in facts.roles.items():
        if role in ref.roles and ref.roles[role] != sig:
            raise UsageError(f"{run_dir}: its {role} spaces differ from {ref.first_run}'s")
