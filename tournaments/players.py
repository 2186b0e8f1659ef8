"""A tournament's players: every checkpoint of the runs given, checked to play one game (the :class:`Player`
record itself is :mod:`selfplay.run`'s)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from selfplay.errors import UsageError
from selfplay.run import Player, RunRecord, checkpoint_steps


def expand_runs(
    run_dirs: list[Path], checkpoints: str = "last", learning_only: bool = False
) -> tuple[list[Player], dict[str, Any]]:
    """Players of every run (``checkpoints``: last, all or STEP,STEP,...; ``learning_only``: only the sides
    that learned, not a frozen opponent) and the runs' shared env facts.

    Runs must share env id and, role by role, observation and action spaces.
    """
    if not run_dirs:
        raise UsageError("no runs given (an empty glob?)")
    check_distinct(run_dirs)
    players: list[Player] = []
    reference: dict[str, Any] | None = None
    for run_dir in run_dirs:
        info = RunRecord.load(run_dir)
        steps = checkpoint_steps(run_dir)
        if not steps:
            raise UsageError(f"{run_dir} has no checkpoints")
        if checkpoints == "last":
            chosen = [steps[-1]]
        elif checkpoints == "all":
            chosen = steps
        else:
            try:
                chosen = sorted({int(s) for s in checkpoints.split(",") if s.strip()})
            except ValueError:
                raise UsageError(f"--checkpoints must be last, all or STEP,STEP,...; got {checkpoints!r}") from None
            missing = [s for s in chosen if s not in steps]
            if missing:
                raise UsageError(f"{run_dir} has no checkpoint at {missing}; it has {steps}")
        facts = _env_facts(info)
        if reference is None:
            reference = facts | {"first_run": str(run_dir)}
        else:
            _check_compatible(reference, facts, run_dir)
        sides = info.learning_sides() if learning_only else list(info.players)
        for step in chosen:
            for side, roles in ((side, info.players[side]) for side in sides):
                players.append(
                    Player(
                        id=f"{Path(run_dir).name}@{step}:{side}",
                        run=str(run_dir),
                        paradigm=info.paradigm,
                        step=step,
                        side=side,
                        policies=dict(roles),
                    )
                )
    assert reference is not None
    reference["records"] = {str(run_dir): RunRecord.load(run_dir).policies for run_dir in run_dirs}
    return players, reference


def check_distinct(run_dirs: list[Path]) -> None:
    """UsageError if a run is given twice (a player never plays itself) or two runs share a folder name
    (their players' ids would clash)."""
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


def _env_facts(info: RunRecord) -> dict[str, Any]:
    roles: dict[str, Any] = {}
    for record in info.policies.values():
        roles.setdefault(record.role, (record.observation_space, record.action_space))
    return {"env": info.env, "env_id": info.env_id, "roles": roles, "env_options": info.env_options}


def _check_compatible(ref: dict[str, Any], facts: dict[str, Any], run_dir: Path) -> None:
    if facts["env_id"] != ref["env_id"]:
        raise UsageError(
            f"{run_dir} is a {facts['env_id']} run, {ref['first_run']} is {ref['env_id']}: cannot play them together"
        )
    for role, sig in facts["roles"].items():
        if role in ref["roles"] and ref["roles"][role] != sig:
            raise UsageError(f"{run_dir}: its {role} spaces differ from {ref['first_run']}'s")
