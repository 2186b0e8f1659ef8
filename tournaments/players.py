"""Players: one checkpoint of one run (a lander team, a racing car) or a scripted anchor."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from selfplay.errors import UsageError
from selfplay.run import RunRecord, checkpoint_dir, checkpoint_steps, split_side


@dataclass(frozen=True)
class Player:
    id: str
    """Unique name: ``RUN@STEP:SIDE`` for checkpoints, the player name for scripted anchors."""
    run: str = ""
    paradigm: str = "scripted"
    step: int = -1
    side: str = ""
    """Which of the run's players (lander: red/blue/team; racing: the car policy)."""
    policies: dict[str, str] = field(default_factory=dict)
    """role -> policy name in the run (lander: descender, attacker; racing: car)."""
    scripted: str = ""

    @property
    def is_scripted(self) -> bool:
        return bool(self.scripted)

    def zip_for(self, role: str) -> Path:
        return checkpoint_dir(Path(self.run), self.step) / f"{self.policies[role]}.zip"


def scripted_player(name: str) -> Player:
    """The scripted anchor ``name``: one of the game's ``EnvEntry.scripted`` (checked by
    :func:`selfplay.paradigms.check_scripted`)."""
    return Player(id=name, scripted=name)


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


def checkpoint_player(text: str, steps: str = "last") -> list[Player]:
    """Players named ``RUN[@STEP][:SIDE]`` (``steps`` = last or all when no @STEP is given).

    SIDE is one of the run's players (lander: red or blue; racing: a car policy);
    without it the run's first learning side (:meth:`RunRecord.learning_sides`) plays.
    """
    from selfplay.run import RunRef

    head, side = split_side(text)
    ref = RunRef.parse(head)
    info, last = ref.resolve()
    side = side or info.learning_sides()[0]
    if side not in info.players:
        raise UsageError(f"{ref.run_dir} has no player {side!r}; it has {', '.join(info.players)}")
    chosen = [ref.step] if ref.step is not None else checkpoint_steps(ref.run_dir) if steps == "all" else [last]
    return [
        Player(
            id=f"{Path(ref.run_dir).name}@{step}:{side}",
            run=str(ref.run_dir),
            paradigm=info.paradigm,
            step=step,
            side=side,
            policies=dict(info.players[side]),
        )
        for step in chosen
    ]
