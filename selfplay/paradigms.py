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
from typing import Any

from selfplay.config import TrainConfig
from selfplay.errors import UsageError

SCRIPTED = ("noop", "random", "heuristic")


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
    """noop, random or heuristic."""

    def __str__(self) -> str:
        return self.kind


Driver = PolicyDriver | SnapshotDriver | ScriptedDriver
NOOP = ScriptedDriver("noop")


def parse_driver(text: str) -> Driver:
    """The driver whose text (``str(driver)``, as run.json's schedule stores it) is ``text``."""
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
        """The slot :meth:`to_dict` wrote, drivers parsed back by :func:`parse_driver`."""
        drivers = {seat: parse_driver(text) for seat, text in data["drivers"].items()}
        return cls(drivers, tuple(data["learners"]), dict(data.get("pool_drivers", {})))


@dataclass(frozen=True)
class Phase:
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
        """The phase :meth:`to_dict` wrote."""
        slots = tuple(Slot.from_dict(slot) for slot in data["slots"])
        return cls(**(data | {"slots": slots, "env_options": dict(data.get("env_options", {}))}))


@dataclass(frozen=True)
class Paradigm:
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
        """The paradigm a run.json ``"schedule"`` (:meth:`to_dict`, through JSON) describes."""
        return cls(
            name=data["name"],
            rotation=data["rotation"],
            policies=dict(data["policies"]),
            frozen=tuple(data["frozen"]),
            phases=tuple(Phase.from_dict(phase) for phase in data["phases"]),
            players={player: dict(roles) for player, roles in data["players"].items()},
        )


def role(seat: str) -> str:
    """``red_descender`` -> ``descender``; ``car_1`` -> ``car``."""
    return seat.split("_", 1)[1] if seat.startswith(("red_", "blue_")) else seat.split("_")[0]


def lander_paradigm(cfg: TrainConfig, seats: list[str]) -> Paradigm:
    red = [s for s in seats if s.startswith("red")]
    blue = [s for s in seats if s.startswith("blue")]
    team = lambda side: {role(s): s for s in side}  # noqa: E731
    every: dict[str, Driver] = {s: PolicyDriver(s) for s in seats}
    steps = cfg.timesteps
    if cfg.paradigm == "single":  # each policy alone in turn, the other landers noop, on its own reward
        policies = {role(s): s for s in red}
        shares = _split(steps, len(red), cfg)
        phases = tuple(
            Phase(
                f"single_{role(seat)}",
                share,
                (Slot({s: (PolicyDriver(role(s)) if s == seat else NOOP) for s in seats}, (role(seat),)),),
                env_options={"reward": "own"},
            )
            for seat, share in zip(red, shares)
        )
        return Paradigm("single", "round_robin", policies, (), phases, {"team": {r: r for r in policies}})
    if cfg.paradigm == "sct":
        policies = {s: s for s in seats}
        if cfg.rotation == "round_robin":
            rollouts = _rollouts(cfg.rotation_steps, cfg)
            slots = tuple(Slot(every, (s,)) for s in seats)
            phase = Phase("sct", steps, slots, rotation_rollouts=rollouts)
        else:
            phase = Phase("sct", steps, (Slot(every, tuple(seats)),))
        return Paradigm("sct", cfg.rotation, policies, (), (phase,), {"red": team(red), "blue": team(blue)})
    if cfg.paradigm == "fot":
        policies = {s: s for s in seats}
        by_role = {role(s): s for s in red}
        pooled = {s: by_role[role(s)] for s in blue} if cfg.pool != "latest" else {}
        phase = Phase("fot", steps, (Slot(every, tuple(red), pooled),))
        return Paradigm("fot", "simultaneous", policies, tuple(blue), (phase,), {"red": team(red), "blue": team(blue)})
    if cfg.paradigm == "selfplay":
        policies = {role(s): s for s in red}
        slots = []
        for ego, other in ((red, blue), (blue, red)):  # the learning side alternates every rollout
            drivers: dict[str, Driver] = {s: PolicyDriver(role(s)) for s in ego}
            drivers |= {s: SnapshotDriver(role(s)) for s in other}
            slots.append(Slot(drivers, tuple(role(s) for s in ego)))
        phase = Phase("selfplay", steps, tuple(slots), deterministic_opponents=True)
        return Paradigm("selfplay", "simultaneous", policies, (), (phase,), {"team": {r: r for r in policies}})
    if cfg.paradigm == "foundation":
        return _foundation(cfg, seats, red, blue)
    raise _not_for_env(cfg.paradigm, "lander", ("single", "sct", "fot", "selfplay", "foundation"))


def _foundation(cfg: TrainConfig, seats: list[str], red: list[str], blue: list[str]) -> Paradigm:
    """Seed 004's foundational curriculum, before SCT and FOT diverge (its final checkpoint is their --init).

    1. isolation: each policy in turn, every other lander noop, on its own reward;
    2. opponents: each policy in turn with the opposing team acting (no update) and
       the net reward; the teammate stays noop;
    3. the red team learns together against the acting blue team;
    4. the same for blue.
    """
    steps = list(cfg.foundation_steps) or _split(cfg.timesteps, 4, cfg)
    team_of = {s: (red if s in red else blue) for s in seats}
    isolation = tuple(Slot({s: (PolicyDriver(s) if s == p else NOOP) for s in seats}, (p,)) for p in seats)
    opponents = tuple(
        Slot({s: (NOOP if s in team_of[p] and s != p else PolicyDriver(s)) for s in seats}, (p,)) for p in seats
    )
    every: dict[str, Driver] = {s: PolicyDriver(s) for s in seats}
    phases = (
        Phase("foundation_isolation", steps[0], isolation, env_options={"reward": "own"}),
        Phase("foundation_opponents", steps[1], opponents),
        Phase("foundation_red_team", steps[2], (Slot(every, tuple(red)),)),
        Phase("foundation_blue_team", steps[3], (Slot(every, tuple(blue)),)),
    )
    team = lambda side: {role(s): s for s in side}  # noqa: E731
    return Paradigm("foundation", "round_robin", {s: s for s in seats}, (), phases, {"red": team(red), "blue": team(blue)})


def racing_paradigm(cfg: TrainConfig, seats: list[str]) -> Paradigm:
    steps = cfg.timesteps
    every: dict[str, Driver] = {s: PolicyDriver(s) for s in seats}
    if cfg.paradigm == "single":
        # One car on the track, observing the layout of the full field so it can race it later.
        solo = {"num_cars": 1, "obs_cars": max(len(seats), 1)}
        phase = Phase("single", steps, (Slot({seats[0]: PolicyDriver("car")}, ("car",)),), env_options=solo)
        return Paradigm("single", "simultaneous", {"car": seats[0]}, (), (phase,), {"car": {"car": "car"}})
    if len(seats) < 2:
        raise UsageError(f"paradigm {cfg.paradigm} needs at least 2 cars (env_options.num_cars)")
    if cfg.paradigm == "sct":
        policies = {s: s for s in seats}
        if cfg.rotation == "round_robin":
            slots = tuple(Slot(every, (s,)) for s in seats)
            phase = Phase("sct", steps, slots, rotation_rollouts=_rollouts(cfg.rotation_steps, cfg))
        else:
            phase = Phase("sct", steps, (Slot(every, tuple(seats)),))
        return Paradigm("sct", cfg.rotation, policies, (), (phase,), {s: {"car": s} for s in seats})
    if cfg.paradigm == "fot":
        policies = {s: s for s in seats}
        pooled = {s: seats[0] for s in seats[1:]} if cfg.pool != "latest" else {}
        phase = Phase("fot", steps, (Slot(every, (seats[0],), pooled),))
        return Paradigm("fot", "simultaneous", policies, tuple(seats[1:]), (phase,), {s: {"car": s} for s in seats})
    if cfg.paradigm == "selfplay":
        slots = tuple(
            Slot({s: (PolicyDriver("car") if s == ego else SnapshotDriver("car")) for s in seats}, ("car",))
            for ego in seats
        )
        phase = Phase("selfplay", steps, slots, deterministic_opponents=True)
        return Paradigm("selfplay", "round_robin", {"car": seats[0]}, (), (phase,), {"car": {"car": "car"}})
    if cfg.paradigm == "alternating":
        policies = {s: s for s in seats}
        slots = tuple(Slot(every, (ego,)) for ego in seats)  # the ego agent alternates after each rollout
        phase = Phase("alternating", steps, slots, deterministic_opponents=True)
        return Paradigm("alternating", "round_robin", policies, (), (phase,), {s: {"car": s} for s in seats})
    raise _not_for_env(cfg.paradigm, "racing", ("single", "sct", "fot", "selfplay", "alternating"))


def seat_alone(seats: list[str], seat: str, policy: str, steps: int) -> Paradigm:
    """``policy`` learns ``seat`` for ``steps`` env steps on its own reward while every other seat noops."""
    slot = Slot({s: (PolicyDriver(policy) if s == seat else NOOP) for s in seats}, (policy,))
    phase = Phase(f"{policy}_alone", steps, (slot,), env_options={"reward": "own"})
    return Paradigm("single", "simultaneous", {policy: seat}, (), (phase,), {})


PARADIGMS = {"lander": lander_paradigm, "racing": racing_paradigm}
ALL_PARADIGMS = ("single", "sct", "fot", "selfplay", "alternating", "foundation")


def build_paradigm(cfg: TrainConfig, seats: list[str]) -> Paradigm:
    if cfg.paradigm not in ALL_PARADIGMS:
        raise UsageError(f"unknown paradigm {cfg.paradigm!r}; valid: {', '.join(ALL_PARADIGMS)}")
    return PARADIGMS[cfg.env](cfg, seats)


def _split(steps: int, parts: int, cfg: TrainConfig) -> list[int]:
    """``steps`` in ``parts`` phases of whole engine steps (multiples of n_envs) that add up."""
    unit = cfg.n_envs
    base = (steps // parts) // unit * unit
    return [base] * (parts - 1) + [steps - base * (parts - 1)]


def _rollouts(rotation_steps: int, cfg: TrainConfig) -> int:
    per_rollout = cfg.ppo.n_steps * cfg.n_envs
    return max(1, math.ceil(rotation_steps / per_rollout))


def _not_for_env(paradigm: str, env: str, valid: tuple[str, ...]) -> UsageError:
    return UsageError(f"paradigm {paradigm!r} does not fit env {env}; valid for {env}: {', '.join(valid)}")
