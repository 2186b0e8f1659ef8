"""The games selfplay knows, by the short names the CLI uses (``lander``, ``racing``), and each game's contract.

Everything outside ``envs/`` learns about a game through its :class:`EnvEntry`: its seats' roles and
sides, how it is seated and scored, what a report records of it and how its observations are laid out.
A new game is a folder in ``envs/`` plus an entry here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from envs.controllers import Controller, NoopController, RandomController

ControllerFactory = Callable[[str, spaces.Space, spaces.Space, np.random.Generator], Controller]
"""Builds a scripted controller for one agent: ``(agent, obs_space, action_space, rng)``."""


def _one_seat_each(env: ParallelEnv, players: int, leg: int) -> tuple[list[tuple[str, ...]], dict | None]:
    """Player i takes the i-th side, rotated by ``leg``."""
    return [(env.possible_agents[(i + leg) % players],) for i in range(players)], None


def _by_return(env: ParallelEnv, returns: list[float], infos: list[dict]) -> dict:
    """Places by episode return, highest first; equal returns share a place."""
    return {"places": [1 + sum(r2 > r for r2 in returns) for r in returns]}


@dataclass(frozen=True)
class ObsLayout:
    """A flat vector observation made of equal named blocks (the lander: 4 landers x 8 floats)."""

    blocks: tuple[str, ...]
    """Block names in order, e.g. own_descender, own_attacker, opponent_descender, opponent_attacker."""
    fields: tuple[str, ...]
    """The fields of every block, e.g. x, y, vx, vy, angle, omega, left, right."""
    metres: tuple[float, float] = (1.0, 1.0)
    """Metres per unit of x and of y."""

    @property
    def width(self) -> int:
        """Floats in the observation."""
        return len(self.blocks) * len(self.fields)

    def others(self, role: str) -> list[slice]:
        """Every block but the seat's own (``own_ROLE``), as slices of the observation.

        :param role: the seat's role, e.g. ``descender`` (``EnvEntry.role``)
        """
        size = len(self.fields)
        return [slice(i * size, (i + 1) * size) for i, name in enumerate(self.blocks) if name != f"own_{role}"]

    def offset(self, block: str, name: str = "") -> int:
        """Index of ``name`` (default the first field) of ``block`` in the observation.

        :param block: one of :attr:`blocks`, e.g. ``opponent_descender``
        :param name: one of :attr:`fields`, e.g. ``vy``; empty: the block's first field
        """
        return self.blocks.index(block) * len(self.fields) + (self.fields.index(name) if name else 0)


@dataclass(frozen=True)
class EnvEntry:
    """A game's contract with the rest of selfplay: how to make it, its seats' roles and sides, how a match seats it
    and scores it, its scripted players and what reports and tournaments read of it."""

    name: str
    """Short name used on the command line."""
    env_id: str
    """Versioned module name, e.g. ``multilander_v0``: a checkpoint records it."""
    make: Callable[..., ParallelEnv]
    """``make(render_mode=None, **options)`` -> the ParallelEnv."""
    scripted: dict[str, ControllerFactory]
    """Scripted players by name (a report's default yardstick is ``heuristic``)."""
    role: Callable[[str], str] = lambda seat: seat
    """Seat -> role (lander: ``red_descender`` -> ``descender``): policies are matched across runs by role."""
    side: Callable[[str], str] = lambda seat: seat
    """Seat -> the side it plays for (lander: ``red``): a player drives one side."""
    seating: Callable[[ParallelEnv, int, int], tuple[list[tuple[str, ...]], dict | None]] = _one_seat_each
    """``(env, players, leg)`` -> each player's seats, and the reset options that seat them (racing: the grid)."""
    result: Callable[[ParallelEnv, list[float], list[dict]], dict] = _by_return
    """``(env, each player's episode return, its first seat's last info)`` -> ``{"places": [...], ...}``:
    1 is best, equal places are a draw; other keys are recorded with the game."""
    players_option: str | None = None
    """Constructor option set to the number of players (racing: num_cars), if the game has one."""
    state: Callable[[ParallelEnv, dict], dict[str, np.ndarray]] = lambda env, infos: {}
    """The state a report records after every step: column -> one value per seat, in ``possible_agents`` order."""
    failures: dict[str, str] = field(default_factory=dict)
    """Boolean state columns that mark a failed game when true at any step, with what they mean
    (a report warns when a player's games mostly fail this way)."""
    goals: dict[str, str] = field(default_factory=dict)
    """Boolean state columns that mark the task done, with what they mean (a report warns when never reached).
    The first is the game's competence yardstick, read at a game's end (:mod:`tournaments.competence`): the
    lander's descender resting on the pad, racing's completed lap."""
    obs_layout: ObsLayout | None = None
    """The observation's named blocks, for the analyses that read positions from it (lander)."""
    action_names: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Role -> the names of its discrete actions."""
    return_name: str = "return"
    """What a player's episode return is called in reports (lander: net reward)."""
    step_seconds: Callable[[ParallelEnv], float] = lambda env: 1.0
    """Simulated seconds per env step."""
    alone_options: dict = field(default_factory=dict)
    """Options of the games where one seat learns alone, every other seat noop (lander: its own reward)."""
    solo_options: Callable[[int], dict] | None = None
    """Options for a game with one player alone, observing a field of this many (racing: one car on the
    track); None: a player alone plays the full game with every other seat noop."""
    training_options: tuple[str, ...] = ()
    """Options that shape how a policy trains, not the game it is rated in (lander: its reward variant; racing:
    the field a solo car observes): dropped from a run's options for tournaments, reports and replays."""
    field_option: str | None = None
    """Option for how many players a seat observes when that can differ from ``players_option`` (racing:
    obs_cars): the setting to train with for games of more players."""

    report: str | None = None
    """Import path of the game's report module, whose ``sections(inputs)`` adds the game's own report sections
    (:mod:`selfplay.commands.reports.game_sections`; lander: ``selfplay.commands.reports.lander``); None: the
    common ones only."""

    def rated_options(self, run_options: dict) -> dict:
        """A run's env options without its training-only ones: the options of the games it is rated in.

        :param run_options: a run's env options (``env_options`` of its run.json); left unchanged
        :return: a new dict, without the keys of :attr:`training_options`
        """
        return {k: v for k, v in run_options.items() if k not in self.training_options}

    def teams(self, env: ParallelEnv) -> dict[str, tuple[str, ...]]:
        """Seats grouped by side, in ``possible_agents`` order.

        :param env: an env of this game
        :return: side -> its seats (lander: ``red`` -> its descender and attacker; racing: each car alone)
        """
        out: dict[str, tuple[str, ...]] = {}
        for seat in env.possible_agents:
            out[self.side(seat)] = (*out.get(self.side(seat), ()), seat)
        return out


def _noop(agent, obs_space, act_space, rng):
    return NoopController(obs_space, act_space)


def _random(agent, obs_space, act_space, rng):
    return RandomController(obs_space, act_space, rng)


def _lander_team(descender: type, attacker: type) -> ControllerFactory:
    def factory(agent, obs_space, act_space, rng):
        return (attacker if agent.endswith("attacker") else descender)(obs_space, act_space)

    return factory


def _lander() -> EnvEntry:
    from envs import multilander_v0  # deferred: a game's modules load when it is first asked for
    from envs.multilander import multilander as ml
    from envs.multilander.strategies import STRATEGIES

    return EnvEntry(
        name="lander",
        env_id="multilander_v0",
        make=multilander_v0.parallel_env,
        scripted={**{name: _lander_team(*team) for name, team in STRATEGIES.items()}, "random": _random, "noop": _noop},
        role=ml.seat_role,
        side=ml.seat_side,
        seating=ml.seating,
        result=ml.result,
        state=lambda env, infos: {
            "out_of_bounds": np.array(env.unwrapped.out_of_bounds()),
            "crashed": np.array(env.unwrapped.crashed),
            "landed": np.array(env.unwrapped.landed()),
        },
        failures={"out_of_bounds": "left the arena"},  # not crashes: attacked, even the heuristic crashes in 9 of 10
        goals={"landed": "landed on the pad"},
        obs_layout=ObsLayout(ml.OBS_BLOCKS, ml.BLOCK_FIELDS, (ml.X_SCALE, ml.Y_SCALE)),
        action_names=ml.ACTION_NAMES,
        return_name="net reward",
        alone_options={"reward": "own"},
        training_options=("reward",),
        step_seconds=lambda env: env.unwrapped.frame_skip / ml.FPS,
        report="selfplay.commands.reports.lander",
    )


def _racing_noop(agent, obs_space, act_space, rng):
    from envs.multiracing.multiracing import NOOP_ACTION  # deferred: racing loads when first asked for

    return NoopController(obs_space, act_space, NOOP_ACTION)  # no gas, no brake: not the zero action


def _racing_driver(style) -> ControllerFactory:
    def factory(agent, obs_space, act_space, rng):
        from envs.multiracing.heuristic import HeuristicDriver  # deferred: racing loads when first asked for

        return HeuristicDriver(obs_space, act_space, style)

    return factory


def _racing() -> EnvEntry:
    from envs import multiracing_v0  # deferred: a game's modules load when it is first asked for
    from envs.multiracing import multiracing as mr
    from envs.multiracing.heuristic import STYLES

    return EnvEntry(
        name="racing",
        env_id="multiracing_v0",
        make=multiracing_v0.parallel_env,
        scripted={
            **{name: _racing_driver(style) for name, style in STYLES.items()},
            "random": _random,
            "noop": _racing_noop,
        },
        role=mr.seat_role,
        side=mr.seat_side,
        seating=mr.seating,
        result=mr.result,
        players_option="num_cars",
        state=mr.report_state,
        goals={"finished": "completed a lap"},
        step_seconds=lambda env: 1.0 / mr.FPS,
        solo_options=lambda field_size: {"num_cars": 1, "obs_cars": field_size},
        training_options=("obs_cars",),
        field_option="obs_cars",
        report="selfplay.commands.reports.racing",
    )


_ENTRIES: dict[str, Callable[[], EnvEntry]] = {"lander": _lander, "racing": _racing}


def env_names() -> list[str]:
    """The registered games' names, sorted."""
    return sorted(_ENTRIES)


def register(name: str, entry: Callable[[], EnvEntry]) -> None:
    """Add a game under ``name`` (``entry()`` builds its :class:`EnvEntry` when first asked for).

    :param name: the short name commands take, e.g. ``lander``; replaces a game registered under it
    :param entry: builds the game's entry; :func:`get_env` calls it on every look-up, so it should be cheap and
        import the game's modules inside
    """
    _ENTRIES[name] = entry


def get_env(name: str) -> EnvEntry:
    """The registry entry for ``name``; ``ValueError`` listing the valid names otherwise.

    :param name: a registered game (:func:`env_names`), e.g. ``lander`` or ``racing``
    """
    if name not in _ENTRIES:
        raise ValueError(f"unknown env {name!r}; valid: {', '.join(env_names())}")
    return _ENTRIES[name]()
