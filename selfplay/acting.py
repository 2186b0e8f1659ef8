"""The one acting engine: what every seat of many games in progress sees, and who acts for it.

A *stream* is one game in progress: a game copy in training (:mod:`selfplay.engine`) and in the DAgger rounds
of imitation (:mod:`selfplay.imitation`), a game of a batch in tournaments, replays and the report's
evaluations (:mod:`tournaments.matches`). A *cell* is one seat of one stream. For every cell, :class:`Actors`
keeps

- what a policy sees of it (:meth:`Actors.view`): the observation itself; channel-first stacked frames of a
  pixel seat (:class:`~selfplay.observations.FrameHistory`, what SB3's ``VecFrameStack`` and
  ``VecTransposeImage`` give); or a LOSI window of past transitions on a vector seat
  (:class:`~selfplay.observations.TransitionHistory`);
- who drives it (:meth:`Actors.bind`): an SB3 policy, a recurrent one (one LSTM state per cell, carried from
  step to step: :class:`~selfplay.policies.RecurrentActor`), a skill policy (one skill in force per cell, chosen
  every k steps: :class:`~selfplay.skills.SkillActor`), or a scripted player, acting greedily or not;

and :meth:`Actors.act` picks the actions of any set of cells with one forward pass per driver for all the
cells it drives (and, on request, one stacked pass for the greedy MLP policies of one network shape:
:class:`~selfplay.fused_ppo.FusedActor`). The learners of a training run are not drivers: they sample from
:meth:`Actors.view` themselves (:mod:`selfplay.learners`). A new kind of policy is wired in here, once.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

from selfplay.fused_ppo import FusedActor
from selfplay.observations import FrameHistory, TransitionHistory, is_pixels
from selfplay.policies import RecurrentActor
from selfplay.skills import SkillActor, SkillPolicy

Streams = Sequence[int] | np.ndarray
"""Stream indices: a list, a range or an integer array."""
Cell = tuple[int, str]
"""``(stream, seat)``: one seat of one game in progress."""
Forward = Callable[[Any, np.ndarray, list[Cell]], "np.ndarray | None"]
"""``forward(driver, obs, cells)``: the actions of a batch of cells, or None to let the driver ``predict``
(the report's evaluations read the policies' latents this way)."""


def by_seat(per_stream: Sequence[dict[str, Any]], seats: Iterable[str]) -> dict[str, np.ndarray]:
    """Per-stream dicts by seat (observations, actions), as one array per seat over the streams.

    :param per_stream: one dict per stream, seat -> its value there (what ``Games.reset`` and ``Games.step`` give
        per copy), in stream order
    :param seats: the seats to gather; every dict must hold each of them
    """
    return {seat: np.stack([x[seat] for x in per_stream]) for seat in seats}


class Binding(NamedTuple):
    """Who drives a cell, what it sees and how it picks."""

    driver: Any
    """Anything with SB3's ``predict(obs, deterministic=...)``; a recurrent policy is wrapped in its
    :class:`~selfplay.policies.RecurrentActor`."""
    frames: int
    """Past steps it sees (0: the observation itself, as scripted players read it)."""
    deterministic: bool


class Actors:
    """What every seat of ``n_streams`` games in progress sees, and who acts for each.

    :param observation_spaces: every seat's own observation space.
    :param action_spaces: every seat's action space.
    :param n_streams: games in progress at once.
    :param depth: the most past steps any policy of these games sees (frames or transitions).
    """

    def __init__(
        self,
        observation_spaces: dict[str, spaces.Space],
        action_spaces: dict[str, spaces.Space],
        n_streams: int,
        depth: int = 1,
    ):
        self.observation_spaces, self.action_spaces, self.n_streams = observation_spaces, action_spaces, n_streams
        self.current = {s: np.zeros((n_streams, *(sp.shape or ())), sp.dtype) for s, sp in observation_spaces.items()}
        """Every seat's latest observation in each stream."""
        self.histories = {
            s: FrameHistory(n_streams, depth, sp) for s, sp in observation_spaces.items() if is_pixels(sp)
        }
        self.contexts = {
            s: TransitionHistory(n_streams, depth, sp, action_spaces[s])
            for s, sp in observation_spaces.items()
            if depth > 1 and s not in self.histories
        }
        self.bindings: dict[Cell, Binding] = {}
        self._stateful: dict[int, tuple[Any, RecurrentActor | SkillActor]] = {}
        """id(policy) -> (the policy, its actor): one LSTM state or skill per cell, whatever the cells' streams."""
        self.stacked = FusedActor()

    # --- what each seat sees -----------------------------------------------------------------
    def start(self, streams: Streams, obs: dict[str, np.ndarray]) -> None:
        """New episodes in ``streams`` from their first observations (by seat, one row per stream): histories and
        windows start afresh, and so does every recurrent driver's state in these streams.

        :param streams: indices of the streams whose episodes start; none: nothing happens
        :param obs: seat -> the streams' first observations, one row per stream in ``streams``' order; a seat left
            out keeps what it had
        """
        streams = list(streams)
        if not streams:
            return
        for seat, rows in obs.items():
            self.current[seat][streams] = rows
            if seat in self.histories:
                self.histories[seat].start(streams, rows)
            if seat in self.contexts:
                self.contexts[seat].start(streams, rows)
        cells = [(k, seat) for k in streams for seat in obs]
        for _, actor in self._stateful.values():
            actor.start(cells)

    def push(
        self,
        streams: Streams,
        obs: dict[str, np.ndarray],
        actions: dict[str, Sequence[Any] | np.ndarray] | None = None,
        rewards: dict[str, np.ndarray] | None = None,
    ) -> None:
        """The next observations of ``streams`` (by seat, one row per stream), after the seats took ``actions``
        and got ``rewards``.

        :param streams: indices of the streams that stepped
        :param obs: seat -> the streams' next observations, one row per stream in ``streams``' order
        :param actions: seat -> the actions the seat took, one per stream (Discrete indices or Box vectors): what a
            LOSI window records; None is allowed only where no seat keeps a window
        :param rewards: seat -> the rewards those actions got, one per stream; None as for ``actions``
        """
        streams = list(streams)
        if not streams:
            return
        for seat, rows in obs.items():
            self.current[seat][streams] = rows
            if seat in self.histories:
                self.histories[seat].push(streams, rows)
            if seat in self.contexts:
                assert actions is not None and rewards is not None, "a LOSI window needs the actions and rewards"
                self.contexts[seat].push(streams, rows, actions[seat], rewards[seat])

    def view(self, seat: str, frames: int, streams: Streams | None = None) -> np.ndarray:
        """``seat``'s observations in ``streams`` (default all) as a policy seeing ``frames`` past steps gets
        them: stacked frames of a pixel seat, a LOSI window of a vector one.

        :param seat: the seat (an agent of the game)
        :param frames: past steps the policy sees (``PPOConfig.steps_seen``), at most the ``depth`` these Actors
            keep; 0, and 1 on a vector seat, give the observation itself
        :param streams: stream indices, in the order of the rows returned; None: every stream
        :return: one row per stream: (B, frames * C, H, W) uint8 for a pixel seat, (B, D + frames * width) float32
            for a LOSI window, else a copy of the observations as the seat's space gives them
        """
        if frames and seat in self.histories:
            return self.histories[seat].view(frames, streams)
        if frames > 1 and seat in self.contexts:
            return self.contexts[seat].view(frames, streams)
        rows = self.current[seat]
        return rows.copy() if streams is None else rows[list(streams)]

    def is_raw(self, seat: str, frames: int) -> bool:
        """Whether a policy seeing ``frames`` past steps of ``seat`` sees the observation itself.

        :param seat: the seat (an agent of the game)
        :param frames: past steps the policy sees, as for :meth:`view`
        """
        return not (frames and seat in self.histories) and not (frames > 1 and seat in self.contexts)

    # --- who acts ----------------------------------------------------------------------------
    def bind(
        self, seat: str, driver: Any, frames: int, deterministic: bool = True, streams: Iterable[int] | None = None
    ) -> None:
        """``driver`` drives ``seat`` in ``streams`` (default all) from now on; a recurrent policy's state in
        these cells starts from zeros.

        :param seat: the seat (an agent of the game)
        :param driver: anything with SB3's ``predict(obs, deterministic=...)``: an SB3 policy, a
            ``RecurrentActorCriticPolicy`` or a :class:`~selfplay.skills.SkillPolicy` (wrapped in one
            :class:`~selfplay.policies.RecurrentActor` or :class:`~selfplay.skills.SkillActor` per policy, shared
            by all the cells it drives) or a scripted player (:meth:`scripted`)
        :param frames: past steps it sees of the seat, as for :meth:`view` (0 for a scripted player)
        :param deterministic: True picks greedily, False samples from the policy's distribution
        :param streams: stream indices it drives the seat in; None: all ``n_streams``
        """
        cells = [(k, seat) for k in (range(self.n_streams) if streams is None else streams)]
        if isinstance(driver, RecurrentActorCriticPolicy | SkillPolicy):
            known = self._stateful.get(id(driver))
            if known is None or known[0] is not driver:  # ids of freed objects are reused
                actor = RecurrentActor(driver) if isinstance(driver, RecurrentActorCriticPolicy) else SkillActor(driver)
                known = self._stateful[id(driver)] = (driver, actor)
            driver = known[1]
            driver.start(cells)
        for cell in cells:
            self.bindings[cell] = Binding(driver, frames, deterministic)

    def scripted(self, factory: Callable[..., Any], seat: str, rng: np.random.Generator) -> Any:
        """A scripted player of ``seat`` drawing from ``rng``.

        :param factory: a game's ``EnvEntry.scripted[kind]``, called as ``factory(seat, observation_space,
            action_space, rng)`` with the seat's spaces
        :param seat: the seat it plays
        :param rng: the generator its random choices draw from (players given one generator draw from it in the order
            they act)
        """
        return factory(seat, self.observation_spaces[seat], self.action_spaces[seat], rng)

    def act(self, cells: Iterable[Cell], forward: Forward | None = None, fuse: bool = False) -> dict[Cell, Any]:
        """The actions of ``cells``: one forward pass per binding (driver, frames seen, way of picking) for all
        the cells it drives, in the order the cells first name them.

        :param cells: ``(stream, seat)`` pairs, each bound by :meth:`bind`
        :param forward: ``forward(driver, obs, cells)`` computing a batch's actions itself, or returning None to let
            the driver ``predict`` (the report's evaluations read the policies' latents this way); never called for
            a recurrent or a skill driver. None: every driver predicts
        :param fuse: stack the greedy MLP policies of one network shape into one pass
            (:class:`~selfplay.fused_ppo.FusedActor`); ignored when ``forward`` is given
        :return: cell -> its action, as the driver's ``predict`` gives it
        """
        groups: dict[tuple[int, int, bool], list[Cell]] = {}
        for cell in cells:
            driver, frames, deterministic = self.bindings[cell]
            groups.setdefault((id(driver), frames, deterministic), []).append(cell)
        views = {key: self._views(members) for key, members in groups.items()}
        chosen = self._fused(groups, views) if fuse and forward is None else {}
        actions: dict[Cell, Any] = {}
        for key, members in groups.items():
            driver, _, deterministic = self.bindings[members[0]]
            batch = chosen.get(key)
            if isinstance(driver, RecurrentActor | SkillActor):
                batch, _ = driver.predict(views[key], deterministic=deterministic, streams=members)
            elif batch is None and forward is not None:
                batch = forward(driver, views[key], members)
            if batch is None:
                batch, _ = driver.predict(views[key], deterministic=deterministic)
            actions.update(zip(members, batch))
        return actions

    def _views(self, cells: list[Cell]) -> np.ndarray:
        """The cells' views (one driver's: the same frames), stacked in the cells' order."""
        frames = self.bindings[cells[0]].frames
        seats = {seat for _, seat in cells}
        if len(seats) == 1:
            return self.view(cells[0][1], frames, [k for k, _ in cells])
        return np.stack([self.view(seat, frames, [k])[0] for k, seat in cells])

    def _fused(self, groups: dict, views: dict) -> dict[tuple[int, int, bool], np.ndarray]:
        """Greedy actions of the groups whose drivers are MLP policies of a shape shared by another group."""
        shapes: dict[Any, list] = {}
        for key, members in groups.items():
            driver, _, deterministic = self.bindings[members[0]]
            shape = self.stacked.shape_of(driver) if deterministic else None
            if shape is not None:
                shapes.setdefault(shape, []).append(key)
        chosen: dict[tuple[int, int, bool], np.ndarray] = {}
        for keys in shapes.values():
            if len(keys) > 1:
                drivers = [self.bindings[groups[k][0]].driver for k in keys]
                chosen.update(zip(keys, self.stacked.greedy(drivers, [views[k] for k in keys])))
        return chosen
