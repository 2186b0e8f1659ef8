"""The one training loop behind every paradigm.

SB3's ``learn()`` owns its env loop, so several policies cannot learn from the
same game steps through it. This loop steps K copies of a multi-agent game
and hands every learning policy's seat to its :class:`~selfplay.learners.Learner`,
which does what SB3's ``collect_rollouts`` does with that policy's own SB3
objects, then the model's own ``train()`` and ``dump_logs()``. Everything else
(drivers, slot rotation, checkpoints) is read from the
:class:`~selfplay.paradigms.Paradigm`. With a :class:`~selfplay.mixture.Mixture`,
every seat the learners do not drive is played, copy by copy, by the member
that copy drew for its episode.

The K copies are the streams of one :class:`~selfplay.acting.Actors`, the acting
engine tournaments, replays and reports use too: it keeps what each seat shows
each policy (pixel seats channel-first and frame-stacked, LOSI's window of past
transitions on vector seats) and acts for every seat the learners do not drive.
Recurrent policies (RecurrentPPO) carry one LSTM state per game copy: a
learner's lives in its :class:`~selfplay.learners.RecurrentLearner`, an acting
one's in the Actors. Both start from zeros at every episode start and whenever
a slot (re)binds the seat's driver (a new turn in round robin, a new opponent
drawn from the pool, a mixture's new draw).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

from envs.registry import get_env
from selfplay.acting import Actors, by_seat
from selfplay.atomic import write_arrays
from selfplay.exploration import Explorer
from selfplay.fused_ppo import FusedActor, network_key
from selfplay.games import GameFactory, Games, make_games
from selfplay.league import League
from selfplay.learners import Learner, RecurrentLearner, RewardScaler, make_learner, unchecked_distributions
from selfplay.mixture import DEFAULT, Mixture
from selfplay.paradigms import NOOP, Paradigm, Phase, PolicyDriver, ScriptedDriver, Slot, SnapshotDriver
from selfplay.policies import snapshot
from selfplay.run import CheckpointState, EngineState
from selfplay.updates import UpdatePool

ROLLOUT_SUFFIX = ".rollout.npz"
"""A checkpoint's file of a learner's rollout in progress: ``NAME.rollout.npz``."""
TORCH_STREAM = 0x70726368
"""Mixed into the seed of torch's generator at a restart point (the learners' action samples)."""
LEAGUE_STREAM = 0x4C47
"""Mixed into the seeds of the league's draws (a turn's opponent, a league exploiter's reset)."""
LEAGUE_DRAW, LEAGUE_RESET = 0, 1
"""The league's two uses of its stream: a turn's opponent, and whether a frozen league exploiter resets."""


StepHook = Callable[["Engine"], None]


@dataclass
class PhaseTimes:
    """Wall seconds of the loop's phases: acting (every seat's actions), env (the games' step), update (PPO)."""

    act: float = 0.0
    env: float = 0.0
    update: float = 0.0

    def timed(self, phase: str, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)``, its wall time added to ``phase``.

        :param phase: the field the time goes to: ``act``, ``env`` or ``update``
        :param fn: the work to time; its time is added even when it raises
        :param args: its positional arguments
        :return: what ``fn`` returns
        """
        start = time.perf_counter()
        try:
            return fn(*args)
        finally:
            setattr(self, phase, getattr(self, phase) + time.perf_counter() - start)


class Acting(NamedTuple):
    """What acts for a seat nobody learns from: an acting policy, a snapshot or a scripted player."""

    predictor: Any
    """Anything with SB3's ``predict(obs, deterministic=...)`` over the K copies."""
    frames: int
    """Frames it sees of a pixel seat (0: the raw observation)."""


@dataclass
class Engine:
    """Runs a paradigm's phases over K game copies, for every policy of ``models``."""

    env_name: str
    paradigm: Paradigm
    models: dict[str, OnPolicyAlgorithm]
    n_envs: int
    seed: int
    env_options: dict[str, Any] = field(default_factory=dict)
    vec: str = "dummy"
    state: EngineState = field(default_factory=EngineState)
    normalize_reward: dict[str, bool] = field(default_factory=dict)
    """Per policy: scale its rewards (see :class:`RewardScaler`); missing = no scaling."""
    scaler_states: dict[str, dict] = field(default_factory=dict)
    """Reward scalers' statistics to resume from."""
    rollouts: dict[str, tuple[dict[str, np.ndarray], dict[str, Any]]] = field(default_factory=dict)
    """Per learner: the rollout in progress to resume (:meth:`~selfplay.learners.Learner.rollout_state`)."""
    pool: Any = None
    """An :class:`~selfplay.pool.OpponentPool` drawing the snapshot drivers' weights and the slots'
    ``pool_drivers`` (None: latest weights, plain FOT)."""
    league: League | None = None
    """The league of a ``league`` run: who each turn's player meets (loaded into the opposing sides' snapshot
    drivers), the payoff table the turns' games fill, and when a player is frozen into it."""
    mixture: Mixture | None = None
    """Opponent strategies drawn per episode for the seats the learners do not drive (fot, selfplay)."""
    mixture_policies: dict[tuple[str, str], Acting] = field(default_factory=dict)
    """(checkpoint member's player id, role) -> its loaded policy and the frames it sees."""
    frame_stacks: dict[str, int] = field(default_factory=dict)
    """Per policy: past steps of its seat it sees (``PPOConfig.steps_seen``: frames of a pixel seat, LOSI's
    window of transitions on a vector one); missing = 1."""
    anchors: dict[str, Any] = field(default_factory=dict)
    """Per learning policy: the :class:`~selfplay.learners.CloneAnchor` whose KL it pays (runs from a clone)."""
    explorers: dict[str, Explorer] = field(default_factory=dict)
    """Per learning policy: its exploration schedules and counts (:mod:`selfplay.exploration`); missing = plain
    PPO."""
    checkpoint_steps: list[int] = field(default_factory=list)
    save_checkpoint: Callable[[Engine], None] | None = None
    on_step: list[StepHook] = field(default_factory=list)
    """Called after every env step (tests, progress bars)."""
    on_update: list[Callable[[Engine, Learner], None]] = field(default_factory=list)
    """Called after every PPO update, before the model's logs are written."""
    workers: int = 1
    """Processes that train the learners' updates (:class:`~selfplay.updates.UpdatePool`; the results do not
    depend on it)."""

    def __post_init__(self) -> None:
        self._last_saved = -1 if self.state.env_steps == 0 else self.state.env_steps  # resumed: saved already
        self.learners = self._make_learners()
        # The phase being played (set by _start_games):
        self.games: Games | None = None
        self.obs: list[dict[str, np.ndarray]] = []
        """Each copy's current observations, by seat."""
        self.actors: Actors | None = None
        """What each seat of each copy shows each policy, and who acts for the seats the learners do not drive."""
        self.episode_returns: list[dict[str, float]] = []
        """Each copy's return so far in its current episode, by seat."""
        self.episode_lengths: list[int] = []
        self.episode_starts: list[int] = []
        """The run's env steps when each copy's current episode began."""
        self.turn_start = 0
        """The run's env steps when the active slot became active (or the games last restarted)."""
        # The active slot (set by _activate):
        self.slot: Slot | None = None
        self.active: list[Learner] = []
        """The slot's learners, each learning from its seat in ``learner_seat``."""
        self.learner_seat: dict[str, str] = {}
        self.drivers: dict[str, Acting] = {}
        """Every seat nobody learns from -> what acts for it (a mixture seat: its default member)."""
        self.mixed: dict[str, list[Acting]] = {}
        """A mixture seat -> what acts for it as each member (the member each copy drew plays)."""
        self.opponent_seats: list[str] = []
        """Seats played by the learners' own snapshots or pool draws; the pool scores games against the first."""
        self.deterministic = False
        self.acting_groups: list[list[Learner]] = []
        """The active learners in groups of one network shape, which act in one stacked pass."""
        self.fused_actor = FusedActor()
        self.updates = UpdatePool([])
        """Trains the learners' complete rollouts (its worker processes live while :meth:`run` runs)."""
        self.timings = PhaseTimes()
        """Seconds spent in each phase of the loop so far."""

    def _make_learners(self) -> dict[str, Learner]:
        """A learner for every policy the paradigm does not freeze, scaling rewards where ``normalize_reward`` says."""
        total = sum(p.steps for p in self.paradigm.phases)
        learners = {}
        for name, model in self.models.items():
            if name in self.paradigm.frozen:
                continue
            scaler = None
            if self.normalize_reward.get(name):
                scaler = RewardScaler(self.n_envs, model.gamma, self.scaler_states.get(name))
            learners[name] = make_learner(
                name,
                model,
                self.n_envs,
                total,
                scaler,
                seed=self._learner_seed(name),
                anchor=self.anchors.get(name),
                explorer=self.explorers.get(name),
            )
            if name in self.rollouts:
                learners[name].restore_rollout(*self.rollouts[name])
        return learners

    def snapshot_state(self) -> CheckpointState:
        """What a checkpoint stores besides the models and the rollouts in progress (``state.json``)."""
        return CheckpointState(
            progress=self.state,
            reward_scalers={n: lrn.scaler.state() for n, lrn in self.learners.items() if lrn.scaler is not None},
            pool=self.pool.state() if self.pool is not None else None,
            mixture=self.mixture.state() if self.mixture is not None else None,
            league=self.league.state() if self.league is not None else None,
            learners={n: lrn.rollout_state()[1] for n, lrn in self.learners.items()},
        )

    def checkpoint_files(self) -> dict[str, Callable[[Path], None]]:
        """A checkpoint's files besides the models: each learner's rollout in progress (``NAME.rollout.npz``)."""
        return {
            f"{name}{ROLLOUT_SUFFIX}": functools.partial(write_arrays, arrays=lrn.rollout_state()[0])
            for name, lrn in self.learners.items()
        }

    # --- the loop ---------------------------------------------------------------
    def run(self) -> None:
        """Play the paradigm's phases from where the state is (a new run, or a checkpoint), saving checkpoints as they
        fall due and a final one."""
        self._checkpoint_if_due()
        pool = UpdatePool(list(self.learners.values()), self.workers, torch.get_num_threads())
        with unchecked_distributions(), pool as self.updates:
            while self.state.phase < len(self.paradigm.phases):
                phase = self.paradigm.phases[self.state.phase]
                if self.state.phase_steps < phase.steps:  # (a run resumed at a phase's last step: done)
                    self._run_phase(phase)
                self.state.phase += 1
                self.state.phase_steps = 0
                self.state.slot = 0
        self._checkpoint_if_due(final=True)

    def _run_phase(self, phase: Phase) -> None:
        """Play ``phase`` from where the state is: its start, or a checkpoint inside it (a resumed run)."""
        try:
            if self.state.phase_steps == 0:
                self._open_games(phase)
                self._activate(phase, self.state.slot)
            else:
                self._restart(phase)
            while self.state.phase_steps < phase.steps:
                assert self.games is not None
                self._step(phase, self.games)
        finally:
            if self.games is not None:
                self.games.close()
                self.games = None

    # --- restart points ---------------------------------------------------------------
    # A phase's start and every checkpoint inside a phase are restart points: every copy starts a new episode,
    # seeded from (seed, phase, env steps), and every generator (torch's, each learner's, the drivers') restarts
    # from (seed, env steps). A run resumed from a checkpoint therefore plays on exactly as the uninterrupted run
    # does, with no game state or generator state to save; the rollout in progress is saved and goes on.
    def _open_games(self, phase: Phase) -> None:
        """New games for ``phase`` at this point of the run, every copy at a new episode; generators reseeded."""
        if self.games is not None:
            self.games.close()
        options = self.env_options | phase.env_options
        base_seed = int(
            np.random.SeedSequence([self.seed, self.state.phase, self.state.env_steps]).generate_state(1)[0]
        )
        self.games = make_games(GameFactory(self.env_name, options), self.n_envs, base_seed, self.vec)
        self._start_games(self.games)
        torch.manual_seed(
            int(np.random.SeedSequence([self.seed, self.state.env_steps, TORCH_STREAM]).generate_state(1)[0])
        )
        for name, lrn in self.learners.items():
            lrn.rng_state = np.random.RandomState(self._learner_seed(name)).get_state(legacy=False)
            if lrn.scaler is not None:
                lrn.scaler.returns[:] = 0.0  # every episode starts afresh

    def _learner_seed(self, name: str) -> int:
        return int(np.random.SeedSequence([self.seed, self.state.env_steps, *name.encode()]).generate_state(1)[0])

    def _restart(self, phase: Phase) -> None:
        """A restart point inside ``phase``: new games, the active slot's drivers bound afresh, the learners'
        rollouts going on from the new episodes."""
        self._open_games(phase)
        self._bind_slot(phase)
        for lrn in self.active:
            lrn.restart(self._view(self.learner_seat[lrn.name], self._frames(lrn.name)))

    def _cuts_episodes(self, phase: Phase) -> bool:
        """Whether the step being played ends at a checkpoint inside ``phase`` (a restart point)."""
        after = self.state.env_steps + self.n_envs
        return (
            self.save_checkpoint is not None
            and any(s <= after for s in self.checkpoint_steps)
            and self.state.phase_steps + self.n_envs < phase.steps
        )

    def _start_games(self, games: Games) -> None:
        """Reset the copies; start the seats' views and every copy's episode."""
        self.obs = games.reset()
        depth = max([1, *self.frame_stacks.values(), *(a.frames for a in self.mixture_policies.values())])
        self.actors = Actors(games.observation_spaces, games.action_spaces, self.n_envs, depth)
        self.actors.start(range(self.n_envs), self._by_seat(self.obs))
        self.episode_returns = [{} for _ in range(self.n_envs)]
        self.episode_lengths = [0] * self.n_envs
        self.episode_starts = [self.state.env_steps] * self.n_envs
        self.turn_start = self.state.env_steps
        if self.mixture is not None:
            self.mixture.draw(range(self.n_envs), self.state.env_steps)

    # --- observations -----------------------------------------------------------------
    def _by_seat(self, per_copy: list[dict[str, Any]]) -> dict[str, np.ndarray]:
        assert self.games is not None
        return by_seat(per_copy, self.games.seats)

    def _view(self, seat: str, frames: int) -> np.ndarray:
        """The K copies' observations of ``seat`` as a policy seeing ``frames`` past steps gets them
        (:meth:`~selfplay.acting.Actors.view`)."""
        assert self.actors is not None
        return self.actors.view(seat, frames)

    def _frames(self, policy: str) -> int:
        return self.frame_stacks.get(policy, 1)

    def _advance_views(
        self, ended: np.ndarray, infos: list[dict], actions: list[dict], rewards: list[dict]
    ) -> dict[str, dict[int, np.ndarray]]:
        """Move the seats' views on to ``self.obs`` (the copies whose episode ended: to their terminal observation,
        then to their new episode's first); returns the learners' views of their terminal observations where they
        are not the observation itself (stacked frames, LOSI windows)."""
        assert self.actors is not None and self.games is not None
        done, live = np.flatnonzero(ended), np.flatnonzero(~ended)
        new = self._by_seat(self.obs)
        windows = list(self.actors.contexts)  # only a LOSI window reads the actions and rewards: none, mostly
        acted = by_seat(actions, windows)
        got = {s: np.array([r.get(s, 0.0) for r in rewards], dtype=np.float32) for s in windows}
        self.actors.push(
            live,
            {s: v[live] for s, v in new.items()},
            {s: a[live] for s, a in acted.items()},
            {s: g[live] for s, g in got.items()},
        )
        terminal: dict[str, dict[int, np.ndarray]] = {}
        if not len(done):
            return terminal
        ends = self._by_seat([infos[k]["terminal_observation"] for k in done])
        self.actors.push(done, ends, {s: a[done] for s, a in acted.items()}, {s: g[done] for s, g in got.items()})
        for name, seat in self.learner_seat.items():
            if not self.actors.is_raw(seat, self._frames(name)):
                terminal[seat] = dict(zip(done.tolist(), self.actors.view(seat, self._frames(name), done)))
        self.actors.start(done, {s: v[done] for s, v in new.items()})
        return terminal

    # --- drivers -------------------------------------------------------------------------
    def _activate(self, phase: Phase, slot_index: int) -> None:
        """Make ``slot_index`` the active slot: bind drivers, refresh snapshots, start rollouts."""
        self.state.slot = slot_index
        self.turn_start = self.state.env_steps
        if self.league is not None:  # a new turn: whom the league's player meets
            self.league.choose(self._league_player(phase.slots[slot_index]), self._league_rng(LEAGUE_DRAW))
        self._bind_slot(phase)
        self.state.slot_start_rollouts = {lrn.name: lrn.rollouts for lrn in self.active}
        for lrn in self.active:
            lrn.begin(self._view(self.learner_seat[lrn.name], self._frames(lrn.name)))

    def _bind_slot(self, phase: Phase) -> None:
        """Bind the active slot's drivers (snapshots and pool draws fresh, scripted players seeded here)."""
        slot = self.slot = phase.slots[self.state.slot]
        self.active = [self.learners[name] for name in slot.learners]
        self.learner_seat, self.drivers, self.mixed = {}, {}, {}
        self.deterministic = phase.deterministic_opponents
        snapshots = slot.snapshot_seats()
        self.opponent_seats = [s for s in slot.drivers if s in snapshots or s in slot.pool_drivers]
        rng = np.random.default_rng([self.seed, self.state.env_steps])
        if self.pool is not None:
            self.pool.maybe_swap(self.state.env_steps, rng)
        self._bind(slot, list(slot.drivers), rng)
        assert self.games is not None
        if self.mixture is not None:
            self._mix(slot, rng)
        for seat in sorted(set(self.games.seats) - set(slot.drivers)):  # seats the paradigm leaves out idle
            self.drivers[seat] = Acting(self._scripted(NOOP, seat, rng), 0)
        self._bind_copies(list(self.drivers), range(self.n_envs))
        groups: dict[Any, list[Learner]] = {}
        for i, lrn in enumerate(self.active):
            key = network_key(lrn.model.policy) if not isinstance(lrn, RecurrentLearner) else None
            groups.setdefault(key if key is not None else ("alone", i), []).append(lrn)
        self.acting_groups = list(groups.values())
        self.fused_actor.clear()

    def _bind(self, slot: Slot, seats: list[str], rng: np.random.Generator) -> None:
        """(Re)bind the drivers of ``seats``; snapshots and pool draws are fresh frozen copies."""
        opponent = self.pool.current if self.pool is not None else None
        weights = self.pool.weights(opponent) if self.pool is not None and opponent is not None else {}
        if self.league is not None:
            live = {name: model.policy for name, model in self.models.items()}
            weights = self.league.opponent_weights(self._league_player(slot), live)
        snapshots: dict[str, Any] = {}

        def frozen(name: str) -> Acting:
            if name not in snapshots:
                snapshots[name] = snapshot(self.models[name].policy)  # the latest weights...
                if name in weights:  # ...or the pool's pick
                    snapshots[name].load_state_dict(weights[name])
            return Acting(snapshots[name], self._frames(name))

        for seat in seats:
            if seat in slot.pool_drivers and opponent is not None:  # fot: a past learner replaces the frozen team
                self.drivers[seat] = frozen(slot.pool_drivers[seat])
                continue
            match slot.drivers[seat]:
                case PolicyDriver(name) if name in slot.learners:
                    self.learner_seat[name] = seat
                case PolicyDriver(name):
                    self.drivers[seat] = Acting(self.models[name].policy, self._frames(name))
                case SnapshotDriver(name):
                    self.drivers[seat] = frozen(name)
                case ScriptedDriver() as scripted:
                    self.drivers[seat] = Acting(self._scripted(scripted, seat, rng), 0)
                case other:
                    raise TypeError(f"seat {seat}: {other!r} is not a driver (see selfplay.paradigms)")

    def _bind_copies(self, seats: list[str], copies) -> None:
        """Let the Actors drive ``seats`` in ``copies`` as bound: a mixture seat by the member each copy drew."""
        assert self.actors is not None
        copies = list(copies)
        for seat in seats:
            if seat not in self.mixed:
                predictor, frames = self.drivers[seat]
                self.actors.bind(seat, predictor, frames, self.deterministic, copies)
                continue
            assert self.mixture is not None
            for k in copies:
                predictor, frames = self.mixed[seat][int(self.mixture.drawn[k])]
                self.actors.bind(seat, predictor, frames, self.deterministic, [k])

    def _mix(self, slot: Slot, rng: np.random.Generator) -> None:
        """Every seat the slot's learners do not drive plays the mixture: the member each copy drew."""
        assert self.mixture is not None

        role = get_env(self.env_name).role
        self.opponent_seats = [s for s in slot.drivers if s in self.drivers]
        for seat in self.opponent_seats:
            chosen = self.mixed[seat] = []
            for member in self.mixture.members:
                if member.id == DEFAULT:
                    chosen.append(self.drivers[seat])
                elif member.is_scripted:
                    chosen.append(Acting(self._scripted(ScriptedDriver(member.scripted), seat, rng), 0))
                else:
                    chosen.append(self.mixture_policies[member.id, role(seat)])

    def _scripted(self, driver: ScriptedDriver, seat: str, rng: np.random.Generator):
        assert self.games is not None
        space = self.games.observation_spaces[seat], self.games.action_spaces[seat]
        return get_env(self.env_name).scripted[driver.kind](seat, *space, rng)

    # --- one step ---------------------------------------------------------------------------
    def _step(self, phase: Phase, games: Games) -> None:
        """One env step of the K copies: act, step the games, count, learn, then what is due between steps."""
        actions = self.timings.timed("act", self._actions)
        self.obs, rewards, ended, truncated, infos = self.timings.timed("env", games.step, actions)
        ended_mask = np.asarray(ended, dtype=bool)
        cut = self._cuts_episodes(phase)
        if cut:  # a restart point: the episodes in flight end here, truncated (their values bootstrap)
            cut_copies = np.flatnonzero(~ended_mask).tolist()
            truncated = [True if k in cut_copies else t for k, t in enumerate(truncated)]
            infos = [
                info | {"terminal_observation": self.obs[k]} if k in cut_copies else info
                for k, info in enumerate(infos)
            ]
            ended_mask = np.ones(self.n_envs, dtype=bool)
        terminal_views = self._advance_views(ended_mask, infos, actions, rewards)
        self._count(rewards, ended_mask, cut_copies if cut else [])
        updated = self._learn(rewards, ended_mask, truncated, infos, terminal_views)
        if self.pool is not None and self.opponent_seats:
            self._feed_pool(updated)
        if self.league is not None:
            self._feed_league(updated)
        for hook in self.on_step:
            hook(self)
        if self._slot_done(phase):
            self._activate(phase, (self.state.slot + 1) % len(phase.slots))
        self._checkpoint_if_due()
        if cut:
            self._restart(phase)

    def _actions(self) -> list[dict[str, Any]]:
        """Every copy's actions by seat: the learners' samples, then the other drivers' predictions."""
        actions: list[dict[str, Any]] = [{} for _ in range(self.n_envs)]
        for lrn, chosen in self._learner_actions():
            seat = self.learner_seat[lrn.name]
            for k, a in enumerate(chosen):
                actions[k][seat] = a
        assert self.actors is not None
        driven = self.actors.act((k, seat) for seat in self.drivers for k in range(self.n_envs))
        for (k, seat), a in driven.items():
            actions[k][seat] = a
        return actions

    def _learner_actions(self) -> list[tuple[Learner, np.ndarray]]:
        """Each active learner's sampled actions; learners of one network shape act in one stacked pass."""
        chosen = []
        for group in self.acting_groups:
            if len(group) == 1:
                chosen.append((group[0], group[0].act()))
                continue
            steps = self.fused_actor([lrn.model.policy for lrn in group], [lrn.obs for lrn in group])
            chosen.extend((lrn, lrn.take(*step)) for lrn, step in zip(group, steps))
        return chosen

    def _count(self, rewards: list[dict[str, float]], ended: np.ndarray, cut: list[int]) -> None:
        """Advance the step counters and every copy's episode; a finished one is credited by :meth:`_end_episode`,
        one ``cut`` at a restart point is not (it did not finish)."""
        self.state.env_steps += self.n_envs
        self.state.phase_steps += self.n_envs
        self.state.episodes += int(ended.sum()) - len(cut)
        for k, rw in enumerate(rewards):
            returns = self.episode_returns[k]
            for seat, r in rw.items():
                returns[seat] = returns.get(seat, 0.0) + r
            self.episode_lengths[k] += 1
            if ended[k] and k not in cut:
                self._end_episode(k)

    def _end_episode(self, k: int) -> None:
        """Credit copy ``k``'s finished episode to whoever learns from each seat now and score it for the pool."""
        returns = self.episode_returns[k]
        for lrn in self.active:
            lrn.add_episode(returns.get(self.learner_seat[lrn.name], 0.0), self.episode_lengths[k])
        scored = self.pool is not None or self.mixture is not None or self.league is not None
        if scored and self.opponent_seats and self.active:
            mine = returns.get(self.learner_seat[self.active[0].name], 0.0)
            theirs = returns.get(self.opponent_seats[0], 0.0)
            score = 1.0 if mine > theirs + 1e-6 else 0.0 if mine < theirs - 1e-6 else 0.5
            if self.pool is not None:
                self.pool.record(score, self.episode_starts[k])
            if self.mixture is not None:
                self.mixture.record(k, score)
            if self.league is not None and self.episode_starts[k] >= self.turn_start:  # a game of this turn only
                assert self.slot is not None
                self.league.record(self._league_player(self.slot), score)
        if self.mixture is not None:
            self.mixture.draw([k], self.state.env_steps)
            self._bind_copies(list(self.mixed), [k])
        self.episode_returns[k], self.episode_lengths[k] = {}, 0
        self.episode_starts[k] = self.state.env_steps

    def _learn(
        self,
        rewards: list[dict[str, float]],
        ended: np.ndarray,
        truncated: list[bool],
        infos: list[dict],
        terminal_views: dict[str, dict[int, np.ndarray]],
    ) -> bool:
        """Every active learner records the step from its seat; those whose rollout is complete train (together),
        then their hooks and logs run. True when one of them updated."""
        ready = []
        for lrn in self.active:
            seat = self.learner_seat[lrn.name]
            if seat in terminal_views:
                terminal = [terminal_views[seat].get(k) for k in range(self.n_envs)]
            else:
                terminal = [info.get("terminal_observation", {}).get(seat) for info in infos]
            r = [rw[seat] for rw in rewards]
            if lrn.record(self._view(seat, self._frames(lrn.name)), r, ended, truncated, terminal):
                ready.append(lrn)
        if ready:
            self.timings.timed("update", self.updates.update, ready)
            self.fused_actor.clear()
        for lrn in ready:
            for hook in self.on_update:
                hook(self, lrn)
            self._dump_logs(lrn)
        return bool(ready)

    def _feed_pool(self, updated: bool) -> None:
        """Let the pool snapshot the learners when due; in fot, after an update, rebind the seats of a new draw."""
        assert self.pool is not None and self.slot is not None
        self.pool.maybe_save(self.state.env_steps, {n: self.models[n].policy for n in self.learners})
        if updated and self.slot.pool_drivers:  # one slot for the whole phase: draw between rollouts
            before = (self.pool.last_swap, self.pool.current)
            rng = np.random.default_rng([self.seed, self.state.env_steps])
            self.pool.maybe_swap(self.state.env_steps, rng)
            if (self.pool.last_swap, self.pool.current) != before:
                self._bind(self.slot, list(self.slot.pool_drivers), rng)
                self._bind_copies(list(self.slot.pool_drivers), range(self.n_envs))

    def _league_player(self, slot: Slot) -> str:
        assert self.league is not None
        return self.league.player_of(slot.learners[0])

    def _league_rng(self, use: int) -> np.random.Generator:
        """The league's generator for ``use`` (:data:`LEAGUE_DRAW` or :data:`LEAGUE_RESET`) at this env step: a
        freeze and the next turn's draw fall on the same step, and must not share their numbers."""
        return np.random.default_rng([self.seed, self.state.env_steps, LEAGUE_STREAM, use])

    def _feed_league(self, updated: bool) -> None:
        """Count the turn's steps for its player; after its update, freeze it into the league when due (and
        put an exploiter back to its starting weights and optimizer state when the league says so)."""
        assert self.league is not None and self.slot is not None
        player = self._league_player(self.slot)
        self.league.player(player).steps += self.n_envs
        if not updated or not self.league.ready_to_freeze(player):
            return
        if self.league.freeze(player, self.state.env_steps, self.models, self._league_rng(LEAGUE_RESET)):
            for role, start in self.league.starting_weights(player).items():
                name = self.league.policies(player)[role]
                self.models[name].policy.load_state_dict(start["policy"])
                self.models[name].policy.optimizer.load_state_dict(start["optimizer"])
                self.updates.reloaded(name)

    def _slot_done(self, phase: Phase) -> bool:
        """Whether the active slot's learners have each finished the phase's ``rotation_rollouts`` (several slots)."""
        return len(phase.slots) > 1 and all(
            lrn.rollouts - self.state.slot_start_rollouts[lrn.name] >= phase.rotation_rollouts for lrn in self.active
        )

    def _dump_logs(self, lrn: Learner) -> None:
        logger = lrn.model.logger
        logger.record("time/env_steps", self.state.env_steps)
        logger.record("run/phase", self.state.phase)
        logger.record("run/phase_name", self.paradigm.phases[self.state.phase].name, exclude="tensorboard")
        if self.pool is not None:
            rate = self.pool.win_rate()
            if rate is not None:
                logger.record("selfplay/win_rate", rate)
            logger.record("selfplay/elo", self.pool.learner_elo)
            logger.record("selfplay/pool_size", len(self.pool.snapshots))
            logger.record("selfplay/opponent", -1 if self.pool.current is None else self.pool.current)
        if self.mixture is not None:
            for member, rate in self.mixture.recent_win_rates().items():
                logger.record(f"mixture/win_rate/{member}", rate)
        lrn.model.dump_logs(lrn.iteration)

    def _checkpoint_if_due(self, final: bool = False) -> None:
        if self.save_checkpoint is None or self.state.env_steps == self._last_saved:
            return
        due = [s for s in self.checkpoint_steps if s <= self.state.env_steps]
        if due or final:
            self.checkpoint_steps = [s for s in self.checkpoint_steps if s > self.state.env_steps]
            self.save_checkpoint(self)
            self._last_saved = self.state.env_steps
