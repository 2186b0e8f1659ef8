"""Run folders: ``run.json``, atomic checkpoints, ``--init`` and ``--resume``.

::

    runs/NAME/
      run.json                      full resolved config, versions, policies, players
      checkpoints/<env_step>/       one plain SB3 zip per policy + state.json
      logs/<policy>/progress.csv    SB3 logger output (and TensorBoard events)
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import time
from dataclasses import asdict, dataclass, field, fields
from importlib.metadata import version
from pathlib import Path
from typing import Any

from selfplay.atomic import write_atomic, write_folder_atomic
from selfplay.config import FIRST_DEFAULTS, PPOConfig, TrainConfig
from selfplay.errors import UsageError

RUN_FORMAT = 1
RUN_FILE = "run.json"
STATE_FILE = "state.json"  # in every checkpoint folder: CheckpointState
PROGRESS_FILE = "progress.csv"  # in every policy's log folder


def package_versions() -> dict[str, str]:
    """The versions of Python and of the packages a run's numbers depend on (recorded in run.json)."""
    names = ("selfplay", "stable-baselines3", "torch", "gymnasium", "pettingzoo", "pymunk", "numpy")
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = version(name)
        except Exception:  # noqa: BLE001 - a missing distribution is just not recorded
            out[name] = "unknown"
    return out


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as indented JSON to ``path``, atomically.

    :param path: the file to write; it is replaced only once the new text is complete
    :param data: JSON-serialisable dict; other values (paths, ...) are written as their ``str``
    """
    text = json.dumps(data, indent=2, sort_keys=False, default=str) + "\n"
    write_atomic(path, lambda tmp: Path(tmp).write_text(text))


OPTIONAL_RECORD_FIELDS = (
    "lstm_hidden_size",
    "context_window",
    "losi_prototypes",
    "context_encoder",
    "skills",
    "skill_period",
    "random_skill",
    "skill_beta_m",
    "skill_beta_s",
)
"""PolicyRecord fields written to run.json only when set (one kind of network each)."""


@dataclass
class PolicyRecord:
    """What run.json says about one policy: enough to rebuild its network without unpickling anything."""

    seat: str
    """The seat whose spaces the policy uses."""
    role: str
    frozen: bool
    algo: str
    """ppo, ppo_klpen, or either prefixed recurrent_, losi_ or skill_ (``policies.algo_key``)."""
    observation_space: dict[str, Any]
    """The seat's observation space as a :func:`selfplay.space_signatures.space_signature`."""
    action_space: dict[str, Any]
    net_arch: list[int]
    activation: str
    policy_class: str = PPOConfig.policy  # runs written before pixel policies have none: they are MlpPolicy
    frame_stack: int = PPOConfig.frame_stack
    lstm_hidden_size: int | None = None
    """Recurrent policies only."""
    context_window: int | None = None
    """LosiPolicy only: transitions its encoder reads."""
    losi_prototypes: int | None = None
    """LosiPolicy only: prototypes of its InfoNCE loss (a buffer of its weights)."""
    context_encoder: str | None = None
    """LosiPolicy only: gru or mlp (runs written before the mlp control have none: gru)."""
    skills: int | None = None
    """SkillPolicy only: M, its skills."""
    skill_period: int | None = None
    """SkillPolicy only: k, the env steps a chosen skill runs."""
    random_skill: bool | None = None
    """SkillPolicy only: whether a uniform draw replaces the selector (the ablation)."""
    skill_beta_m: float | None = None
    """SkillPolicy only: the weight of the discriminator's intrinsic reward it trained with."""
    skill_beta_s: float | None = None
    """SkillPolicy only: the weight of the selector's entropy reward it trained with."""

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyRecord:
        """The record of a run.json ``policies`` entry (unknown keys ignored).

        :param data: one value of run.json's ``policies`` (:meth:`to_dict`); fields it lacks take their defaults
        """
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})

    def to_dict(self) -> dict[str, Any]:
        """The record as run.json stores it (optional fields left out where unset)."""
        return {k: v for k, v in asdict(self).items() if v is not None or k not in OPTIONAL_RECORD_FIELDS}

    def network(self) -> tuple:
        """What must match for one policy's weights to load into another's network."""
        return (
            self.policy_class,
            list(self.net_arch),
            self.activation,
            self.frame_stack,
            self.lstm_hidden_size,
            self.context_window,
            self.losi_prototypes,
            self.encoder,
            self.skills,
        )

    @property
    def encoder(self) -> str | None:
        """LosiPolicy's context encoder (gru where run.json predates the field); None for other networks."""
        return (self.context_encoder or "gru") if self.policy_class == "LosiPolicy" else None

    @property
    def steps_seen(self) -> int:
        """Past steps of its seat the policy sees: stacked frames, or LOSI's context window."""
        return self.context_window or self.frame_stack


@dataclass
class RunRecord:
    """``run.json``: the resolved config, versions, the schedule, the policies and the players a run produces."""

    env: str
    env_id: str
    paradigm: str
    config: dict[str, Any]
    """:meth:`selfplay.config.TrainConfig.to_dict` (see :meth:`train_config`)."""
    schedule: dict[str, Any]
    """:meth:`selfplay.paradigms.Paradigm.to_dict`."""
    policies: dict[str, PolicyRecord]
    players: dict[str, dict[str, str]]
    """What the run produces for tournaments: player (a side) -> {role: policy}."""
    init: dict[str, Any] | None = None
    """``--init``: {"run", "step", "policies": {policy: its source policy}}."""
    status: str = "running"
    """running or finished."""
    checkpoints: list[int] = field(default_factory=list)
    created: str = ""
    versions: dict[str, str] = field(default_factory=dict)
    format: int = RUN_FORMAT

    @classmethod
    def new(cls, **values: Any) -> RunRecord:
        """A new run's record, stamped with the time and :func:`package_versions`.

        :param values: the record's other fields (``env``, ``env_id``, ``paradigm``, ``config``, ``schedule``,
            ``policies``, ``players``, optionally ``init``, ...), but not ``created`` nor ``versions``
        """
        return cls(**values, created=time.strftime("%Y-%m-%dT%H:%M:%S%z"), versions=package_versions())

    @classmethod
    def load(cls, run_dir: str | os.PathLike) -> RunRecord:
        """``RUN/run.json``; a one-line UsageError if it is missing, unreadable or not a run of this format.

        :param run_dir: the run folder, e.g. ``runs/NAME``
        """
        path = Path(run_dir) / RUN_FILE
        if not path.exists():
            raise UsageError(f"{run_dir} is not a selfplay run (no {RUN_FILE})")
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise UsageError(f"{path} is corrupt: {e}") from None
        if not isinstance(data, dict) or data.get("format") != RUN_FORMAT or "policies" not in data:
            raise UsageError(f"{path} is not a selfplay run file of format {RUN_FORMAT}")
        known = {f.name for f in fields(cls)}
        try:
            values = {k: v for k, v in data.items() if k in known}
            values["policies"] = {name: PolicyRecord.from_dict(r) for name, r in data["policies"].items()}
            return cls(**values)
        except (TypeError, AttributeError) as e:
            raise UsageError(f"{path} is not a selfplay run file of format {RUN_FORMAT}: {e}") from None

    def save(self, run_dir: str | os.PathLike) -> None:
        """Write ``RUN/run.json``, atomically.

        :param run_dir: the run folder (made if missing)
        """
        data = asdict(self) | {"policies": {name: r.to_dict() for name, r in self.policies.items()}}
        write_json(Path(run_dir) / RUN_FILE, {"format": data.pop("format")} | data)

    def train_config(self) -> TrainConfig:
        """The run's training config (a run.json that names no set of defaults was trained on the first one)."""
        return TrainConfig.from_dict({"defaults": FIRST_DEFAULTS} | self.config)

    @property
    def env_options(self) -> dict[str, Any]:
        """The game options the run trained with (a copy)."""
        return dict(self.config.get("env_options", {}))

    @property
    def frozen(self) -> set[str]:
        """The policies the run's paradigm never trains (fot's frozen team)."""
        return set(self.schedule.get("frozen", ()))

    def learning_sides(self) -> list[str]:
        """The run's players with a policy that learned (sct: red and blue; fot: the learners), else its first."""
        sides = [side for side, roles in self.players.items() if any(p not in self.frozen for p in roles.values())]
        return sides or [next(iter(self.players))]


def split_side(text: str) -> tuple[str, str]:
    """``RUN[@STEP][:SIDE]`` -> (``RUN[@STEP]``, SIDE or ""); a ':' inside the path is not a side.

    :param text: a checkpoint player name; only the text after its last ``:`` can be a side, and not if it has a ``/``
    """
    head, sep, side = text.rpartition(":")
    return (head, side) if sep and "/" not in side else (text, "")


@dataclass(frozen=True)
class Player:
    """Anything that plays a side of a game: a checkpoint of a run (its policies by role) or a scripted player."""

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
    member: str = ""
    """A frozen member of a league run (``PLAYER@STEP``, :mod:`selfplay.league`): its zips are in
    ``RUN/league/MEMBER/`` instead of a checkpoint's folder."""

    @property
    def is_scripted(self) -> bool:
        """Whether the player is a scripted one (no checkpoint)."""
        return bool(self.scripted)

    def zip_for(self, role: str) -> Path:
        """The checkpoint zip of the player's policy for ``role``.

        :param role: a role of the game the player's run has a policy for (a key of :attr:`policies`)
        """
        folder = league_dir(self.run) / self.member if self.member else checkpoint_dir(Path(self.run), self.step)
        return folder / f"{self.policies[role]}.zip"

    @classmethod
    def of_checkpoint(cls, run_dir: str | os.PathLike, info: RunRecord, step: int, side: str) -> Player:
        """The player ``side`` of ``run_dir``'s checkpoint at ``step`` (``info``: its run.json), id ``RUN@STEP:SIDE``.

        :param run_dir: the run folder; its name starts the id.
        :param info: the run's record, which names the side's policies.
        :param step: a checkpoint's env step.
        :param side: one of ``info.players``.
        """
        return cls(
            id=f"{Path(run_dir).name}@{step}:{side}",
            run=str(run_dir),
            paradigm=info.paradigm,
            step=step,
            side=side,
            policies=dict(info.players[side]),
        )


def member_names(run_dir: str | os.PathLike) -> list[str]:
    """The frozen members of a league run, ``PLAYER@STEP``, by player and then step ([] for any other run).

    :param run_dir: a run folder
    """
    folder = league_dir(run_dir)
    names = [p.name.rpartition("@") for p in folder.iterdir() if p.is_dir()] if folder.is_dir() else []
    ordered = sorted((who, int(at)) for who, sep, at in names if who and sep and at.isdigit() and who[0] != ".")
    return [f"{who}@{at}" for who, at in ordered]


def member_player(text: str) -> Player | None:
    """The league member ``RUN/league/PLAYER@STEP`` names (id ``RUN_NAME/league/PLAYER@STEP``), or None when
    ``text`` is not a member's path.

    :param text: a player name
    :raises UsageError: the league has no such member
    """
    path = Path(text)
    if path.parent.name != league_dir("").name or not (path.parent.parent / RUN_FILE).is_file():
        return None
    run_dir, member = path.parent.parent, path.name
    player, at, step = member.rpartition("@")
    if not at or not step.isdigit() or not path.is_dir():
        members = member_names(run_dir)
        raise UsageError(f"{run_dir} has no league member {member!r}; it has {', '.join(members) or 'none'}")
    info = RunRecord.load(run_dir)
    return Player(
        id=f"{run_dir.name}/{path.parent.name}/{member}",
        run=str(run_dir),
        paradigm=info.paradigm,
        step=int(step),
        side=player,
        policies=dict(info.players[player]),
        member=member,
    )


def scripted_player(name: str) -> Player:
    """The scripted anchor ``name``.

    :param name: one of the game's ``EnvEntry.scripted``; not checked here (:func:`selfplay.paradigms.check_scripted`
        does); it is also the player's id
    """
    return Player(id=name, scripted=name)


def checkpoint_player(text: str, steps: str = "last") -> list[Player]:
    """Players named ``RUN[@STEP][:SIDE]`` (``steps`` = last or all when no @STEP is given), or the league member
    ``RUN/league/PLAYER@STEP`` (:func:`member_player`).

    :param text: ``RUN[@STEP][:SIDE]``; SIDE is one of the run's players (lander: red or blue; racing: a car
        policy); without it the run's first learning side (:meth:`RunRecord.learning_sides`) plays
    :param steps: which checkpoints when ``text`` has no @STEP: ``last`` (the latest one) or ``all`` (every
        complete one, in step order)
    :raises UsageError: not a run, a STEP that is not a number, no checkpoints, no checkpoint at STEP, or no player
        SIDE
    """
    member = member_player(text)
    if member is not None:
        return [member]
    head, side = split_side(text)
    ref = RunRef.parse(head)
    info, last = ref.resolve()
    side = side or info.learning_sides()[0]
    if side not in info.players:
        raise UsageError(f"{ref.run_dir} has no player {side!r}; it has {', '.join(info.players)}")
    chosen = [ref.step] if ref.step is not None else checkpoint_steps(ref.run_dir) if steps == "all" else [last]
    return [Player.of_checkpoint(ref.run_dir, info, step, side) for step in chosen]


def checkpoint_steps(run_dir: Path) -> list[int]:
    """Steps of the complete checkpoints of a run (incomplete ones never get their final name).

    :param run_dir: the run folder
    :return: env steps in ascending order; [] when the run has no ``checkpoints`` folder
    """
    folder = Path(run_dir) / "checkpoints"
    if not folder.is_dir():
        return []
    return sorted(int(p.name) for p in folder.iterdir() if p.is_dir() and p.name.isdigit())


def league_dir(run_dir: str | os.PathLike) -> Path:
    """``RUN/league/``: a league run's frozen members (``PLAYER@STEP/``, plain SB3 zips) and starting weights.

    :param run_dir: the run folder
    """
    return Path(run_dir) / "league"


def checkpoint_dir(run_dir: Path, step: int) -> Path:
    """``RUN/checkpoints/STEP/``: a checkpoint's folder.

    :param run_dir: the run folder
    :param step: the checkpoint's env step (it need not exist)
    """
    return Path(run_dir) / "checkpoints" / str(step)


def log_dir(run_dir: str | os.PathLike, policy: str) -> Path:
    """``RUN/logs/POLICY/``: the policy's SB3 logger output, ``progress.csv`` and TensorBoard events.

    :param run_dir: the run folder
    :param policy: a policy name of the run (a key of run.json's ``policies``)
    """
    return Path(run_dir) / "logs" / policy


def progress_csv(run_dir: str | os.PathLike, policy: str) -> Path:
    """``RUN/logs/POLICY/progress.csv``: one row per PPO update of the policy.

    :param run_dir: the run folder
    :param policy: a policy name of the run; a frozen policy never updates and has no such file
    """
    return log_dir(run_dir, policy) / PROGRESS_FILE


@dataclass
class EngineState:
    """Where a run is; saved with every checkpoint so ``--resume`` continues from there."""

    env_steps: int = 0
    """Env steps of the game so far, over all copies and phases."""
    phase: int = 0
    phase_steps: int = 0
    slot: int = 0
    episodes: int = 0
    slot_start_rollouts: dict[str, int] = field(default_factory=dict)
    """Each active learner's updates when the slot became active (rotation counts from there)."""

    def to_dict(self) -> dict[str, Any]:
        """The state as ``state.json`` stores it."""
        return asdict(self)


@dataclass
class CheckpointState:
    """A checkpoint's ``state.json``: where the run is and what its learners and opponents carry besides the
    models (the rollouts in progress are arrays beside it, ``NAME.rollout.npz``).

    On disk the :class:`EngineState` fields sit at the top level, next to the others.
    """

    progress: EngineState
    reward_scalers: dict[str, dict] = field(default_factory=dict)
    """policy -> :meth:`selfplay.learners.RewardScaler.state` (an imitation run: what each value head was fitted
    under)."""
    pool: dict[str, Any] | None = None
    """:meth:`selfplay.pool.OpponentPool.state`, for runs with an opponent pool."""
    mixture: dict[str, Any] | None = None
    """:meth:`selfplay.mixture.Mixture.state`, for runs against a mixture."""
    league: dict[str, Any] | None = None
    """:meth:`selfplay.league.League.state`, for league runs."""
    learners: dict[str, dict] | None = None
    """policy -> its rollout's counters (:meth:`selfplay.learners.Learner.rollout_state`); None for imitation."""

    def to_json(self) -> dict[str, Any]:
        """The state as ``state.json`` stores it (:meth:`from_json` reads it back)."""
        optional = {"pool": self.pool, "mixture": self.mixture, "league": self.league, "learners": self.learners}
        extra = {k: v for k, v in optional.items() if v is not None}
        return self.progress.to_dict() | {"reward_scalers": self.reward_scalers} | extra

    @classmethod
    def load(cls, folder: Path) -> CheckpointState:
        """``folder/state.json``; ValueError (or OSError) if it is unreadable or holds no engine state: the
        checkpoint is damaged.

        :param folder: a checkpoint's folder (:func:`checkpoint_dir`)
        """
        saved = json.loads((Path(folder) / STATE_FILE).read_text())
        if not isinstance(saved, dict) or "env_steps" not in saved:
            raise ValueError(f"{STATE_FILE} holds no engine state")
        others = {
            name: saved.pop(name)
            for name in ("reward_scalers", "pool", "mixture", "league", "learners")
            if name in saved
        }
        try:
            return cls(EngineState(**saved), **others)
        except TypeError as e:
            raise ValueError(f"{STATE_FILE}: {e}") from None


def write_checkpoint(run_dir: Path, step: int, files: dict[str, Any], state: CheckpointState) -> Path:
    """Write ``files`` (name -> callable(path)) and ``state`` (state.json) into a temp folder, then rename it.

    The folder appears under its final name only when every file is written,
    so a killed run leaves no half checkpoint behind.

    :param run_dir: the run folder
    :param step: the checkpoint's env step, its folder's name
    :param files: file name -> a callable that writes that file at the path it is given (e.g. a policy's zip)
    :param state: the checkpoint's state, written as ``state.json``
    :return: the checkpoint's folder; one that already exists for ``step`` is kept as it is and nothing is written
    """

    def fill(tmp: Path) -> None:
        for name, write in files.items():
            write(tmp / name)
        (tmp / STATE_FILE).write_text(json.dumps(state.to_json(), indent=2) + "\n")

    return write_folder_atomic(checkpoint_dir(run_dir, step), fill)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_temp(run_dir: Path) -> list[Path]:
    """Delete the ``.tmp-STEP-PID`` checkpoint folders of writers that are no longer alive.

    :param run_dir: the run folder; a live writer's temp folder (another process still writing) is kept
    :return: the folders deleted
    """
    folder = Path(run_dir) / "checkpoints"
    removed = []
    for tmp in sorted(folder.glob(".tmp-*-*")) if folder.is_dir() else []:
        pid = tmp.name.rpartition("-")[2]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(tmp, ignore_errors=True)
            removed.append(tmp)
    return removed


def set_aside_damaged(run_dir: Path, step: int) -> Path:
    """Rename a damaged checkpoint out of the way (kept, never deleted) so the step can be written again.

    :param run_dir: the run folder
    :param step: the damaged checkpoint's env step; it must exist
    :return: its new folder, ``checkpoints/.damaged-STEP`` (``.damaged-STEP-N`` when that is taken)
    """
    folder = checkpoint_dir(run_dir, step)
    target = folder.parent / f".damaged-{step}"
    n = 1
    while target.exists():
        n += 1
        target = folder.parent / f".damaged-{step}-{n}"
    os.replace(folder, target)
    return target


@dataclass(frozen=True)
class RunRef:
    """``RUN`` or ``RUN@STEP`` from the command line."""

    run_dir: Path
    step: int | None

    @classmethod
    def parse(cls, text: str) -> RunRef:
        """``RUN`` or ``RUN@STEP`` as a reference; a one-line UsageError for a step that is not a number.

        :param text: a run folder, optionally followed by ``@`` and a checkpoint's env step; the last ``@`` splits
        """
        path, sep, step = text.rpartition("@") if "@" in text else (text, "", "")
        if sep and not step.isdigit():
            raise UsageError(f"bad checkpoint reference {text!r}: use RUN or RUN@STEP")
        return cls(Path(path), int(step) if sep else None)

    def resolve(self) -> tuple[RunRecord, int]:
        """(run.json, checkpoint step) after checking the run and the step exist."""
        info = RunRecord.load(self.run_dir)
        steps = checkpoint_steps(self.run_dir)
        if not steps:
            raise UsageError(f"{self.run_dir} has no checkpoints")
        if self.step is None:
            return info, steps[-1]
        if self.step not in steps:
            raise UsageError(f"{self.run_dir} has no checkpoint at step {self.step}; it has {steps}")
        return info, self.step
