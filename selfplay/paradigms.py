"""Training paradigms as data: which policies exist, who drives each seat, who learns.

One engine (``selfplay.engine``) runs every paradigm. A paradigm is a list of
phases; a phase cycles through *slots*; a slot says who drives each seat and
which policies learn while it is active:

- a driver is a :class:`PolicyDriver` (the live policy), a :class:`SnapshotDriver`
  (a frozen deep copy of a policy, refreshed each time the slot becomes
  active) or a :class:`ScriptedDriver` (``noop``, ``random``, ``heuristic``);
  run.json's ``schedule`` stores each as its text (``policy:NAME``,
  ``snapshot:NAME``, the scripted player's name), which :func:`parse_driver`
  reads back;
- each learner drives exactly one seat in each slot and learns from it;
- ``pool_drivers`` (fot with a pool) name seats whose driver the opponent pool
  replaces, whenever it draws a past snapshot, by that snapshot of a learner;
- a phase with several slots moves to the next one after its learners have
  each finished ``rotation_rollouts`` rollouts (round robin, seed 004; one
  rollout for seed 002's alternating ego car).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from selfplay.config import TrainConfig
from selfplay.errors import UsageError

if TYPE_CHECKING:  # the CLI lists the paradigms without loading the games
    from envs.registry import EnvEntry


@dataclass(frozen=True)
class PolicyDriver:
    """The live policy ``policy`` drives the seat; when it is a learner of the slot, it learns from the seat."""

    policy: str

    def __str__(self) -> str:
        return f"policy:{self.policy}"


@dataclass(frozen=True)
class SnapshotDriver:
    """A frozen copy of ``policy`` drives the seat: its weights when the slot became active, or the pool's pick."""

    policy: str

    def __str__(self) -> str:
        return f"snapshot:{self.policy}"


@dataclass(frozen=True)
class ScriptedDriver:
    """A scripted player of the game's registry entry (``EnvEntry.scripted``) drives the seat."""

    kind: str
    """A name of the game's scripted players: noop, random, heuristic, or one of its strategies."""

    def __str__(self) -> str:
        return self.kind


def check_scripted(entry, env, name: str) -> None:
    """UsageError unless the game has a scripted player ``name`` that can drive every seat of ``env`` (e.g. pixel
    games).

    :param entry: the game's registry entry (:class:`envs.registry.EnvEntry`), whose ``scripted`` holds the players
    :param env: a game made with the options it will play under; each seat's spaces are offered to the player
    :param name: a key of ``entry.scripted`` (``noop``, ``random``, ``heuristic`` or one of the game's strategies)
    :raises UsageError: ``name`` is not one of the game's scripted players, or it refuses a seat's spaces
    """
    import numpy as np  # deferred: the CLI lists the paradigms without loading numpy

    if name not in entry.scripted:
        raise UsageError(f"unknown scripted player {name!r} for {entry.name}; valid: {', '.join(entry.scripted)}")
    for seat in env.possible_agents:
        try:
            entry.scripted[name](seat, env.observation_space(seat), env.action_space(seat), np.random.default_rng(0))
        except ValueError as e:
            raise UsageError(f"player {name!r} cannot play this game: {e}") from None


def playable_scripted(entry, env, names) -> tuple[list[str], list[str]]:
    """Of the scripted players ``names``, those that can play ``env``'s seats (:func:`check_scripted`), in order,
    and why each of the others cannot.

    :param entry: the game's registry entry (:class:`envs.registry.EnvEntry`)
    :param env: a game made with the options it will play under
    :param names: scripted player names to try, e.g. ``entry.scripted`` itself
    :return: (the playable names in ``names``' order, one UsageError message per refused name)
    """
    playable, refusals = [], []
    for name in names:
        try:
            check_scripted(entry, env, name)
            playable.append(name)
        except UsageError as e:
            refusals.append(str(e))
    return playable, refusals


Driver = PolicyDriver | SnapshotDriver | ScriptedDriver
NOOP = ScriptedDriver("noop")


def parse_driver(text: str) -> Driver:
    """The driver whose text (``str(driver)``, as run.json's schedule stores it) is ``text``.

    :param text: ``policy:NAME``, ``snapshot:NAME`` or a scripted player's name (any text without a ``:``)
    :raises ValueError: ``text`` is empty, names another kind before its ``:`` or no name after it
    """
    kind, sep, name = text.partition(":")
    if not sep and text:
        return ScriptedDriver(text)
    if kind == "policy" and name:
        return PolicyDriver(name)
    if kind == "snapshot" and name:
        return SnapshotDriver(name)
    raise ValueError(f"unknown driver {text!r}: expected policy:NAME, snapshot:NAME or a scripted player's name")


@dataclass(frozen=True)
class Slot:
    """Who drives every seat while the slot is active, and which policies learn from it."""

    drivers: dict[str, Driver]
    """seat -> who drives it."""
    learners: tuple[str, ...]
    """Policies that collect and update while this slot is active."""
    pool_drivers: dict[str, str] = field(default_factory=dict)
    """seat -> learning policy whose pool snapshots drive the seat when the pool draws one (fot)."""

    def snapshot_seats(self) -> list[str]:
        """The seats a :class:`SnapshotDriver` drives (self-play's opponents), in seat order."""
        return [seat for seat, driver in self.drivers.items() if isinstance(driver, SnapshotDriver)]

    def to_dict(self) -> dict[str, Any]:
        """The slot as run.json stores it, each driver as its text."""
        return asdict(self) | {"drivers": {seat: str(driver) for seat, driver in self.drivers.items()}}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Slot:
        """The slot :meth:`to_dict` wrote, drivers parsed back by :func:`parse_driver`.

        :param data: a slot of run.json's schedule (``drivers``, ``learners``, optionally ``pool_drivers``)
        """
        drivers = {seat: parse_driver(text) for seat, text in data["drivers"].items()}
        return cls(drivers, tuple(data["learners"]), dict(data.get("pool_drivers", {})))


@dataclass(frozen=True)
class Phase:
    """A stretch of a paradigm's schedule: its env steps, its slots (taken in turn) and the game's options."""

    name: str
    steps: int
    """Env steps of the game in this phase."""
    slots: tuple[Slot, ...]
    rotation_rollouts: int = 1
    """Rollouts each learner of a slot completes before the next slot (ignored with one slot)."""
    env_options: dict[str, Any] = field(default_factory=dict)
    deterministic_opponents: bool = False
    """Acting (non-learning) policies and snapshots pick their greedy action."""

    def to_dict(self) -> dict[str, Any]:
        """The phase as run.json stores it (see :meth:`Slot.to_dict`)."""
        return asdict(self) | {"slots": tuple(slot.to_dict() for slot in self.slots)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Phase:
        """The phase :meth:`to_dict` wrote.

        :param data: a phase of run.json's schedule: the :class:`Phase` fields, its slots as :meth:`Slot.to_dict`
        """
        slots = tuple(Slot.from_dict(slot) for slot in data["slots"])
        return cls(**(data | {"slots": slots, "env_options": dict(data.get("env_options", {}))}))


@dataclass(frozen=True)
class Paradigm:
    """A training schedule: the policies, which are frozen, and the phases the engine plays in order."""

    name: str
    rotation: str
    """simultaneous or round_robin, as the user would describe it."""
    policies: dict[str, str]
    """policy -> the seat whose spaces it uses."""
    frozen: tuple[str, ...]
    """Policies that never update."""
    phases: tuple[Phase, ...]
    players: dict[str, dict[str, str]]
    """What the run produces for tournaments: player -> {role: policy}."""

    def to_dict(self) -> dict[str, Any]:
        """The schedule as run.json stores it (``"schedule"``), drivers as their text."""
        return asdict(self) | {"phases": tuple(phase.to_dict() for phase in self.phases)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Paradigm:
        """The paradigm a run.json ``"schedule"`` (:meth:`to_dict`, through JSON) describes.

        :param data: run.json's ``schedule``; JSON lists are turned back into the tuples the fields hold
        """
        return cls(
            name=data["name"],
            rotation=data["rotation"],
            policies=dict(data["policies"]),
            frozen=tuple(data["frozen"]),
            phases=tuple(Phase.from_dict(phase) for phase in data["phases"]),
            players={player: dict(roles) for player, roles in data["players"].items()},
        )


def build_paradigm(cfg: TrainConfig, entry: EnvEntry, env) -> Paradigm:
    """The schedule of ``cfg.paradigm`` for the game ``entry`` (its seats, sides and roles from ``env``).

    :param cfg: the training config: ``paradigm``, ``timesteps`` and the options of that paradigm (``rotation``,
        ``pool``, ``foundation_steps``, ``imitate_rounds``, ...)
    :param entry: the game's registry entry: its sides, roles and the options it plays alone under
    :param env: a game made with the run's options; its seats make up the sides (``entry.teams(env)``)
    :raises UsageError: an unknown paradigm, one that does not fit the game (:func:`fitting_paradigms`), or a
        paradigm of several players on a game of one side
    """
    if cfg.paradigm not in ALL_PARADIGMS:
        raise UsageError(f"unknown paradigm {cfg.paradigm!r}; valid: {', '.join(ALL_PARADIGMS)}")
    sides = [list(seats) for seats in entry.teams(env).values()]
    valid = fitting_paradigms(entry, env)
    if cfg.paradigm not in valid:
        raise UsageError(
            f"paradigm {cfg.paradigm!r} does not fit env {entry.name}; valid for {entry.name}: {', '.join(valid)}"
        )
    if cfg.paradigm not in ("single", "imitate") and len(sides) < 2:
        raise UsageError(
            f"paradigm {cfg.paradigm} needs at least 2 players, this game has {len(sides)}"
            + (f" ({entry.players_option})" if entry.players_option else "")
        )
    return _BUILDERS[cfg.paradigm](cfg, entry, sides)


def fitting_paradigms(entry: EnvEntry, env) -> tuple[str, ...]:
    """The paradigms a game supports: ``foundation`` needs teams (sides of several seats), ``alternating``
    (seed 002's ego car) sides of one seat each.

    :param entry: the game's registry entry, which groups the seats into sides (``entry.teams``)
    :param env: a game made with the options it will play under; its seats make up the sides
    :return: names of :data:`ALL_PARADIGMS`, in that order
    """
    teams = any(len(seats) > 1 for seats in entry.teams(env).values())
    return tuple(
        p for p in ALL_PARADIGMS if not (p == "foundation" and not teams) and not (p == "alternating" and teams)
    )


def _players(entry: EnvEntry, sides: list[list[str]]) -> dict[str, dict[str, str]]:
    """Every side as a player: side -> {role: its seat's policy}, for paradigms with one policy per seat."""
    return {entry.side(side[0]): {entry.role(s): s for s in side} for side in sides}


def _shared_player(entry: EnvEntry, side: list[str]) -> dict[str, dict[str, str]]:
    """The one player of a paradigm with one policy per role: named after the role when a side is one seat."""
    roles = {entry.role(s): entry.role(s) for s in side}
    return {next(iter(roles)) if len(side) == 1 else "team": roles}


def _single(cfg: TrainConfig, entry: EnvEntry, sides: list[list[str]]) -> Paradigm:
    """Each role of the first side alone in turn, on its own reward; with ``solo_options`` (racing) alone on the
    field, otherwise with every other seat noop."""
    first, seats = sides[0], [s for side in sides for s in side]
    policies = {entry.role(s): s for s in first}
    if entry.solo_options is not None:  # one car on the track, observing the layout of the full field
        phase = Phase(
            "single",
            cfg.timesteps,
            (Slot({first[0]: PolicyDriver(entry.role(first[0]))}, (entry.role(first[0]),)),),
            env_options=entry.solo_options(len(seats)),
        )
        return Paradigm("single", "simultaneous", policies, (), (phase,), _shared_player(entry, first))
    phases = tuple(
        Phase(
            f"single_{entry.role(seat)}",
            share,
            (Slot({s: (PolicyDriver(entry.role(s)) if s == seat else NOOP) for s in seats}, (entry.role(seat),)),),
            env_options=dict(entry.alone_options),
        )
        for seat, share in zip(first, _split(cfg.timesteps, len(first), cfg))
    )
    return Paradigm("single", "round_robin", policies, (), phases, _shared_player(entry, first))


def _sct(cfg: TrainConfig, entry: EnvEntry, sides: list[list[str]]) -> Paradigm:
    """Every seat's own policy learns at once (or one at a time with ``--rotation round_robin``)."""
    seats = [s for side in sides for s in side]
    every: dict[str, Driver] = {s: PolicyDriver(s) for s in seats}
    if cfg.rotation == "round_robin":
        phase = Phase(
            "sct",
            cfg.timesteps,
            tuple(Slot(every, (s,)) for s in seats),
            rotation_rollouts=_rollouts(cfg.rotation_steps, cfg),
        )
    else:
        phase = Phase("sct", cfg.timesteps, (Slot(every, tuple(seats)),))
    return Paradigm("sct", cfg.rotation, {s: s for s in seats}, (), (phase,), _players(entry, sides))


def _fot(cfg: TrainConfig, entry: EnvEntry, sides: list[list[str]]) -> Paradigm:
    """The first side learns against the others, frozen (with a snapshot pool, past snapshots of the learner of
    the same role may take their seats)."""
    from selfplay.pool import SNAPSHOT_POOLS  # deferred: the CLI lists the paradigms without torch

    first, seats = sides[0], [s for side in sides for s in side]
    others = [s for s in seats if s not in first]
    by_role = {entry.role(s): s for s in first}
    pooled = {s: by_role[entry.role(s)] for s in others} if cfg.pool in SNAPSHOT_POOLS else {}
    every: dict[str, Driver] = {s: PolicyDriver(s) for s in seats}
    phase = Phase(
        "fot", cfg.timesteps, (Slot(every, tuple(first), pooled),), deterministic_opponents=cfg.greedy_opponents
    )
    return Paradigm("fot", "simultaneous", {s: s for s in seats}, tuple(others), (phase,), _players(entry, sides))


def _selfplay(cfg: TrainConfig, entry: EnvEntry, sides: list[list[str]]) -> Paradigm:
    """One policy per role drives every side; the learning side alternates every rollout and the others play
    its latest snapshot."""
    slots = []
    for ego in sides:
        drivers: dict[str, Driver] = {
            s: (PolicyDriver(entry.role(s)) if s in ego else SnapshotDriver(entry.role(s)))
            for side in sides
            for s in side
        }
        slots.append(Slot(drivers, tuple(entry.role(s) for s in ego)))
    phase = Phase("selfplay", cfg.timesteps, tuple(slots), deterministic_opponents=True)
    rotation = "simultaneous" if len(sides[0]) > 1 else "round_robin"  # a team's roles learn together
    return Paradigm(
        "selfplay", rotation, {entry.role(s): s for s in sides[0]}, (), (phase,), _shared_player(entry, sides[0])
    )


def _alternating(cfg: TrainConfig, entry: EnvEntry, sides: list[list[str]]) -> Paradigm:
    """Seed 002: every seat has its policy; the ego seat learns for one rollout while the others act greedily."""
    seats = [s for side in sides for s in side]
    every: dict[str, Driver] = {s: PolicyDriver(s) for s in seats}
    phase = Phase(
        "alternating", cfg.timesteps, tuple(Slot(every, (ego,)) for ego in seats), deterministic_opponents=True
    )
    return Paradigm("alternating", "round_robin", {s: s for s in seats}, (), (phase,), _players(entry, sides))


def _foundation(cfg: TrainConfig, entry: EnvEntry, sides: list[list[str]]) -> Paradigm:
    """Seed 004's foundational curriculum, before SCT and FOT diverge (its final checkpoint is their --init).

    1. isolation: each policy in turn, every other seat noop, on its own reward;
    2. opponents: each policy in turn with the opposing sides acting (no update) and
       the game's reward; its teammates stay noop;
    3. each side in turn learns together against the acting others.
    """
    seats = [s for side in sides for s in side]
    steps = list(cfg.foundation_steps) or _split(cfg.timesteps, 2 + len(sides), cfg)
    side_of = {s: side for side in sides for s in side}
    isolation = tuple(Slot({s: (PolicyDriver(s) if s == p else NOOP) for s in seats}, (p,)) for p in seats)
    opponents = tuple(
        Slot({s: (NOOP if s in side_of[p] and s != p else PolicyDriver(s)) for s in seats}, (p,)) for p in seats
    )
    every: dict[str, Driver] = {s: PolicyDriver(s) for s in seats}
    phases = (
        Phase("foundation_isolation", steps[0], isolation, env_options=dict(entry.alone_options)),
        Phase("foundation_opponents", steps[1], opponents),
        *(
            Phase(f"foundation_{entry.side(side[0])}_team", n, (Slot(every, tuple(side)),))
            for side, n in zip(sides, steps[2:])
        ),
    )
    return Paradigm("foundation", "round_robin", {s: s for s in seats}, (), phases, _players(entry, sides))


def _imitate(cfg: TrainConfig, entry: EnvEntry, sides: list[list[str]]) -> Paradigm:
    """An imitation foundation (:mod:`selfplay.imitation`): one policy per role, cloned from the teachers.

    Round 0 is behaviour cloning (the teachers drive the learning side); each later round is a DAgger round
    (the clones drive and the teachers label). In every round the opposing side of each game copy is drawn
    per episode from ``imitate_opponents``, which the slots do not show.
    """
    seats = [s for side in sides for s in side]
    policies = {entry.role(s): s for s in sides[0]}
    cloning = Slot({s: ScriptedDriver(teacher_of(cfg, entry.role(s))) for s in seats}, tuple(policies))
    dagger = Slot({s: PolicyDriver(entry.role(s)) for s in seats}, tuple(policies))
    phases = tuple(
        Phase("behaviour_cloning" if r == 0 else f"dagger_{r}", n, (cloning if r == 0 else dagger,))
        for r, n in enumerate(_split(cfg.timesteps, cfg.imitate_rounds, cfg))
    )
    return Paradigm("imitate", "simultaneous", policies, (), phases, _shared_player(entry, sides[0]))


def _league(cfg: TrainConfig, entry: EnvEntry, sides: list[list[str]]) -> Paradigm:
    """AlphaStar's league (:mod:`selfplay.league`): every league player has a policy per role; the players take
    turns of one rollout, on each side in turn, against the opponent the league draws for the turn (the
    opposing sides' snapshot drivers, which the engine loads with that opponent's weights)."""
    from selfplay.league import league_players, league_policy  # deferred: the CLI lists the paradigms without torch

    players = [p.name for p in league_players(cfg)]
    slots = []
    for player in players:
        for ego in sides:
            drivers: dict[str, Driver] = {
                s: PolicyDriver(league_policy(player, entry.role(s)))
                if s in ego
                else SnapshotDriver(league_policy(player, entry.role(s)))
                for side in sides
                for s in side
            }
            slots.append(Slot(drivers, tuple(league_policy(player, entry.role(s)) for s in ego)))
    phase = Phase("league", cfg.timesteps, tuple(slots), deterministic_opponents=True)
    policies = {league_policy(p, entry.role(s)): s for p in players for s in sides[0]}
    teams = {p: {entry.role(s): league_policy(p, entry.role(s)) for s in sides[0]} for p in players}
    return Paradigm("league", "round_robin", policies, (), (phase,), teams)


def teacher_of(cfg: TrainConfig, role: str) -> str:
    """The scripted player that teaches ``role``: its ``ROLE=NAME`` entry of ``imitate_teacher``, else the entry
    without a role (default ``heuristic``).

    :param cfg: the training config, whose ``imitate_teacher`` entries are ``NAME`` or ``ROLE=NAME``
    :param role: a role of the game, e.g. ``descender``
    """
    named = dict(item.split("=", 1) for item in cfg.imitate_teacher if "=" in item)
    plain = [item for item in cfg.imitate_teacher if "=" not in item]
    return named.get(role, plain[0] if plain else "heuristic")


def seat_alone(seats: list[str], seat: str, policy: str, steps: int, env_options: dict[str, Any]) -> Paradigm:
    """``policy`` learns ``seat`` for ``steps`` env steps while every other seat noops, under ``env_options``.

    :param seats: every seat of the game (``env.possible_agents``); all but ``seat`` are driven by ``noop``
    :param seat: the seat the policy drives and learns from; its spaces size the policy
    :param policy: name of the one learning policy (the schedule's only policy, and the phase is ``POLICY_alone``)
    :param steps: env steps of the game in the one phase
    :param env_options: game options of the phase, usually the game's ``alone_options`` (the lander's own reward)
    :return: a one-phase ``single`` paradigm with no players for tournaments
    """
    slot = Slot({s: (PolicyDriver(policy) if s == seat else NOOP) for s in seats}, (policy,))
    phase = Phase(f"{policy}_alone", steps, (slot,), env_options=dict(env_options))
    return Paradigm("single", "simultaneous", {policy: seat}, (), (phase,), {})


ALL_PARADIGMS = ("single", "sct", "fot", "selfplay", "alternating", "foundation", "imitate", "league")
_BUILDERS = {
    "single": _single,
    "sct": _sct,
    "fot": _fot,
    "selfplay": _selfplay,
    "alternating": _alternating,
    "foundation": _foundation,
    "imitate": _imitate,
    "league": _league,
}


def _split(steps: int, parts: int, cfg: TrainConfig) -> list[int]:
    """``steps`` in ``parts`` phases of whole engine steps (multiples of n_envs) that add up."""
    unit = cfg.n_envs
    base = (steps // parts) // unit * unit
    return [base] * (parts - 1) + [steps - base * (parts - 1)]


def _rollouts(rotation_steps: int, cfg: TrainConfig) -> int:
    per_rollout = cfg.ppo.n_steps * cfg.n_envs
    return max(1, math.ceil(rotation_steps / per_rollout))
