"""The one training loop behind every paradigm.

SB3's ``learn()`` owns its env loop, so several policies cannot learn from the
same game steps through it. This loop steps K copies of a multi-agent game
and, for every learning policy, does what SB3's ``collect_rollouts`` does with
that policy's own SB3 objects: ``policy(obs)`` for actions, values and
log-probs, ``rollout_buffer.add``, timeout bootstrapping, GAE, then the
model's own ``train()`` and ``dump_logs()``. Everything else (drivers, slot
rotation, checkpoints) is read from the :class:`~selfplay.paradigms.Paradigm`.

Pixel seats reach every policy channel-first and frame-stacked through one
:class:`~selfplay.observations.FrameHistory` per seat. Recurrent policies
(RecurrentPPO) carry one LSTM state per game copy: a learner's lives in its
:class:`RecurrentLearner`, an acting one's in a
:class:`~selfplay.policies.RecurrentActor`. Both start from zeros at every
episode start and whenever a slot (re)binds the seat's driver (a new turn
in round robin, a new opponent drawn from the pool).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3 import PPO
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.utils import obs_as_tensor

from selfplay.games import GameFactory, make_games
from selfplay.observations import FrameHistory, is_pixels
from selfplay.paradigms import Paradigm, Phase, Slot
from selfplay.policies import RecurrentActor, snapshot


@dataclass
class EngineState:
    """Where a run is; saved with every checkpoint so ``--resume`` continues from there."""

    env_steps: int = 0
    """Env steps of the game so far, over all copies and phases."""
    phase: int = 0
    phase_steps: int = 0
    slot: int = 0
    episodes: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


REWARD_CLIP = 10.0  # scaled rewards are clipped to +-this (VecNormalize's clip_reward)


class RewardScaler:
    """Divides rewards by the running std of the discounted return, as SB3's VecNormalize does."""

    def __init__(self, n_envs: int, gamma: float, state: dict | None = None):
        self.gamma = gamma
        self.returns = np.zeros(n_envs)
        self.rms = RunningMeanStd(shape=())
        if state:
            self.rms.mean, self.rms.var, self.rms.count = state["mean"], state["var"], state["count"]

    def __call__(self, rewards: np.ndarray, ended) -> np.ndarray:
        self.returns = self.returns * self.gamma + rewards
        self.rms.update(self.returns)
        self.returns[np.asarray(ended, dtype=bool)] = 0.0
        return np.clip(rewards / np.sqrt(self.rms.var + 1e-8), -REWARD_CLIP, REWARD_CLIP).astype(np.float32)

    def state(self) -> dict:
        return {"mean": float(self.rms.mean), "var": float(self.rms.var), "count": float(self.rms.count)}


class Learner:
    """A policy learning from one seat in each of K game copies through its SB3 model."""

    def __init__(self, name: str, model: PPO, n_envs: int, total_timesteps: int, scaler: RewardScaler | None = None):
        self.name, self.model, self.n_envs = name, model, n_envs
        self.scaler = scaler
        self.buffer = model.rollout_buffer
        self.discrete = isinstance(model.action_space, spaces.Discrete)
        self.low = getattr(model.action_space, "low", None)
        self.high = getattr(model.action_space, "high", None)
        model._setup_learn(total_timesteps, callback=None, reset_num_timesteps=model.num_timesteps == 0)
        self.rollouts = 0
        self.iteration = 0

    def begin(self, obs: np.ndarray) -> None:
        """Start a fresh rollout from ``obs`` (K, ...); a partial one is dropped."""
        self.buffer.reset()
        self.obs = obs
        self.episode_starts = np.ones(self.n_envs, dtype=bool)
        self.model.policy.set_training_mode(False)

    def act(self) -> np.ndarray:
        with torch.no_grad():
            actions, self.values, self.log_probs = self.model.policy(obs_as_tensor(self.obs, self.model.device))
        self.actions = actions.cpu().numpy()
        if self.low is not None:
            return np.clip(self.actions, self.low, self.high)
        return self.actions

    def record(self, obs, rewards, ended, truncated, terminal_obs) -> bool:
        """Store one step; train when the buffer is full. Returns True after an update."""
        rewards = np.asarray(rewards, dtype=np.float32)
        if self.scaler is not None:
            rewards = self.scaler(rewards, ended)
        for k in np.flatnonzero(truncated):  # a time limit is not a terminal state: bootstrap (SB3 issue 633)
            t_obs = self.model.policy.obs_to_tensor(terminal_obs[k])[0]
            with torch.no_grad():
                rewards[k] += self.model.gamma * float(self._terminal_value(k, t_obs))
        actions = self.actions.reshape(-1, 1) if self.discrete else self.actions
        self._add(actions, rewards)
        self.model.num_timesteps += self.n_envs
        self.obs, self.episode_starts = obs, np.asarray(ended, dtype=bool)
        if not self.buffer.full:
            return False
        with torch.no_grad():
            last_values = self._values(obs_as_tensor(obs, self.model.device))
        self.buffer.compute_returns_and_advantage(last_values=last_values, dones=self.episode_starts)
        self.model._update_current_progress_remaining(self.model.num_timesteps, self.model._total_timesteps)
        self.model.train()
        self.rollouts += 1
        self.iteration += 1
        self.buffer.reset()
        self.model.policy.set_training_mode(False)
        return True

    def _terminal_value(self, k: int, t_obs: torch.Tensor) -> torch.Tensor:
        return self.model.policy.predict_values(t_obs)[0, 0]

    def _add(self, actions: np.ndarray, rewards: np.ndarray) -> None:
        self.buffer.add(self.obs, actions, rewards, self.episode_starts, self.values, self.log_probs)

    def _values(self, obs: torch.Tensor) -> torch.Tensor:
        return self.model.policy.predict_values(obs)

    def mean_reward(self) -> float | None:
        buf = self.model.ep_info_buffer
        return float(np.mean([e["r"] for e in buf])) if buf else None


class RecurrentLearner(Learner):
    """A RecurrentPPO policy learning from one seat in K copies: sb3-contrib's ``collect_rollouts`` step by step.

    ``lstm_states`` are the actor's and critic's (h, c), each (layers, K, hidden),
    before the current step; the buffer stores them with every sample.
    """

    def begin(self, obs: np.ndarray) -> None:
        super().begin(obs)
        lstm = self.model.policy.lstm_actor
        zeros = lambda: torch.zeros(lstm.num_layers, self.n_envs, lstm.hidden_size, device=self.model.device)  # noqa: E731
        self.lstm_states = RNNStates((zeros(), zeros()), (zeros(), zeros()))
        # The states are zeros already, so an episode-start flag would change nothing but make sb3-contrib's
        # train() step the rollout's first sequence through the LSTM one sample at a time (GAE never reads it).
        self.episode_starts = np.zeros(self.n_envs, dtype=bool)

    def _starts(self) -> torch.Tensor:
        return torch.tensor(self.episode_starts, dtype=torch.float32, device=self.model.device)

    def act(self) -> np.ndarray:
        with torch.no_grad():
            obs = obs_as_tensor(self.obs, self.model.device)
            actions, self.values, self.log_probs, self.next_states = self.model.policy(obs, self.lstm_states, self._starts())
        self.actions = actions.cpu().numpy()
        if self.low is not None:
            return np.clip(self.actions, self.low, self.high)
        return self.actions

    def _terminal_value(self, k: int, t_obs: torch.Tensor) -> torch.Tensor:
        vf = self.next_states.vf  # the critic's state after the episode's last observation
        state = (vf[0][:, k : k + 1].contiguous(), vf[1][:, k : k + 1].contiguous())
        no_start = torch.zeros(1, dtype=torch.float32, device=self.model.device)
        return self.model.policy.predict_values(t_obs, state, no_start)[0, 0]

    def _add(self, actions: np.ndarray, rewards: np.ndarray) -> None:
        self.buffer.add(self.obs, actions, rewards, self.episode_starts, self.values, self.log_probs,
                        lstm_states=self.lstm_states)
        self.lstm_states = self.next_states

    def _values(self, obs: torch.Tensor) -> torch.Tensor:
        return self.model.policy.predict_values(obs, self.lstm_states.vf, self._starts())


def make_learner(name: str, model, n_envs: int, total_timesteps: int, scaler: RewardScaler | None = None) -> Learner:
    kind = RecurrentLearner if isinstance(model.policy, RecurrentActorCriticPolicy) else Learner
    return kind(name, model, n_envs, total_timesteps, scaler)


StepHook = Callable[["Engine"], None]


@dataclass
class Engine:
    """Runs a paradigm's phases over K game copies, for every policy of ``models``."""

    env_name: str
    paradigm: Paradigm
    models: dict[str, PPO]
    n_envs: int
    seed: int
    env_options: dict[str, Any] = field(default_factory=dict)
    vec: str = "dummy"
    state: EngineState = field(default_factory=EngineState)
    normalize_reward: dict[str, bool] = field(default_factory=dict)
    """Per policy: scale its rewards (see :class:`RewardScaler`); missing = no scaling."""
    scaler_states: dict[str, dict] = field(default_factory=dict)
    """Reward scalers' statistics to resume from."""
    pool: Any = None
    """An :class:`~selfplay.pool.OpponentPool` drawing the ``snapshot:`` drivers and the slots'
    ``pool_drivers`` (None: latest weights, plain FOT)."""
    frame_stacks: dict[str, int] = field(default_factory=dict)
    """Per policy: frames it sees of a pixel seat (``PPOConfig.frame_stack``); missing = 1."""
    checkpoint_steps: list[int] = field(default_factory=list)
    save_checkpoint: Callable[["Engine"], None] | None = None
    on_step: list[StepHook] = field(default_factory=list)
    """Called after every env step (tests, progress bars)."""
    on_update: list[Callable[["Engine", "Learner"], None]] = field(default_factory=list)
    """Called after every PPO update, before the model's logs are written."""

    def __post_init__(self) -> None:
        self._last_saved = -1 if self.state.env_steps == 0 else self.state.env_steps  # resumed: saved already
        total = sum(p.steps for p in self.paradigm.phases)
        self.learners = {
            name: make_learner(
                name,
                model,
                self.n_envs,
                total,
                RewardScaler(self.n_envs, model.gamma, self.scaler_states.get(name))
                if self.normalize_reward.get(name)
                else None,
            )
            for name, model in self.models.items()
            if name not in self.paradigm.frozen
        }

    def snapshot_state(self) -> dict[str, Any]:
        """What a checkpoint stores besides the models (``state.json``)."""
        scalers = {n: lrn.scaler.state() for n, lrn in self.learners.items() if lrn.scaler is not None}
        pool = {"pool": self.pool.state()} if self.pool is not None else {}
        return self.state.to_dict() | {"reward_scalers": scalers} | pool

    # --- the loop ---------------------------------------------------------------
    def run(self) -> None:
        self._checkpoint_if_due()
        while self.state.phase < len(self.paradigm.phases):
            phase = self.paradigm.phases[self.state.phase]
            self._run_phase(phase)
            self.state.phase += 1
            self.state.phase_steps = 0
            self.state.slot = 0
        self._checkpoint_if_due(final=True)

    def _run_phase(self, phase: Phase) -> None:
        options = self.env_options | phase.env_options
        base_seed = int(np.random.SeedSequence([self.seed, self.state.phase, self.state.env_steps]).generate_state(1)[0])
        self.games = make_games(GameFactory(self.env_name, options), self.n_envs, base_seed, self.vec)
        try:
            self.obs = self.games.reset()
            depth = max([1, *self.frame_stacks.values()])
            self.histories = {
                seat: FrameHistory(self.n_envs, depth, space)
                for seat, space in self.games.observation_spaces.items()
                if is_pixels(space)
            }
            for seat, history in self.histories.items():
                history.start(range(self.n_envs), self._raw(seat))
            self.episode_returns: list[dict[str, float]] = [{} for _ in range(self.n_envs)]
            self.episode_lengths = [0] * self.n_envs
            self._activate(phase, self.state.slot)
            while self.state.phase_steps < phase.steps:
                self._step(phase)
        finally:
            self.games.close()

    # --- observations -----------------------------------------------------------------
    def _raw(self, seat: str) -> np.ndarray:
        return np.stack([o[seat] for o in self.obs])

    def _view(self, seat: str, frames: int) -> np.ndarray:
        """The K copies' observations of ``seat`` as a policy seeing ``frames`` frames gets them (0: raw, scripted)."""
        if frames and seat in self.histories:
            return self.histories[seat].view(frames)
        return self._raw(seat)

    def _frames(self, policy: str) -> int:
        return self.frame_stacks.get(policy, 1)

    def _advance_frames(self, ended: np.ndarray, infos: list[dict]) -> dict[str, dict[int, np.ndarray]]:
        """Move the pixel seats' histories on to ``self.obs``; returns the learners' views of their terminal frames."""
        if not self.histories:  # vector observations: nothing to stack
            return {}
        done = np.flatnonzero(ended)
        live = np.flatnonzero(~ended)
        terminal: dict[str, dict[int, np.ndarray]] = {}
        learner_frames = {seat: self._frames(name) for name, seat in self.learner_seat.items()}
        for seat, history in self.histories.items():
            new = self._raw(seat)
            history.push(live, new[live])
            if len(done):
                history.push(done, np.stack([infos[k]["terminal_observation"][seat] for k in done]))
                if seat in learner_frames:
                    terminal[seat] = dict(zip(done.tolist(), history.view(learner_frames[seat], done)))
                history.start(done, new[done])
        return terminal

    # --- drivers -------------------------------------------------------------------------
    def _activate(self, phase: Phase, slot_index: int) -> None:
        """Make ``slot_index`` the active slot: bind drivers, refresh snapshots, start rollouts."""
        self.state.slot = slot_index
        slot: Slot = phase.slots[slot_index]
        self.slot = slot
        self.active = [self.learners[name] for name in slot.learners]
        self.learner_seat: dict[str, str] = {}
        self.drivers: dict[str, tuple[Any, int]] = {}  # seat -> (predictor, frames) for every non-learning seat
        self.opponent_seats = [s for s, d in slot.drivers.items() if d.startswith("snapshot:") or s in slot.pool_drivers]
        rng = np.random.default_rng([self.seed, self.state.env_steps])
        if self.pool is not None:
            self.pool.maybe_swap(self.state.env_steps, rng)
        self._bind(slot, list(slot.drivers), rng)
        for seat in sorted(set(self.games.seats) - set(slot.drivers)):  # seats the paradigm leaves out idle
            self.drivers[seat] = (self._scripted("noop", seat, rng), 0)
        self.deterministic = phase.deterministic_opponents
        self.slot_start_rollouts = {lrn.name: lrn.rollouts for lrn in self.active}
        for lrn in self.active:
            seat = self.learner_seat[lrn.name]
            lrn.begin(self._view(seat, self._frames(lrn.name)))

    def _bind(self, slot: Slot, seats: list[str], rng: np.random.Generator) -> None:
        """(Re)bind the drivers of ``seats``; snapshots and pool draws are fresh frozen copies."""
        opponent = self.pool.current if self.pool is not None else None
        weights = self.pool.weights(opponent) if opponent is not None else {}
        snapshots: dict[str, Any] = {}

        def frozen(name: str):
            if name not in snapshots:
                snapshots[name] = snapshot(self.models[name].policy)  # the latest weights...
                if name in weights:  # ...or the pool's pick
                    snapshots[name].load_state_dict(weights[name])
            return self._acting(snapshots[name])

        for seat in seats:
            kind, _, name = slot.drivers[seat].partition(":")
            if seat in slot.pool_drivers and opponent is not None:  # fot: a past learner replaces the frozen team
                source = slot.pool_drivers[seat]
                self.drivers[seat] = (frozen(source), self._frames(source))
            elif kind == "policy" and name in slot.learners:
                self.learner_seat[name] = seat
            elif kind == "policy":
                self.drivers[seat] = (self._acting(self.models[name].policy), self._frames(name))
            elif kind == "snapshot":
                self.drivers[seat] = (frozen(name), self._frames(name))
            else:
                self.drivers[seat] = (self._scripted(slot.drivers[seat], seat, rng), 0)

    def _acting(self, policy):
        return RecurrentActor(policy) if isinstance(policy, RecurrentActorCriticPolicy) else policy

    def _scripted(self, name: str, seat: str, rng: np.random.Generator):
        from envs.registry import get_env

        space = self.games.observation_spaces[seat], self.games.action_spaces[seat]
        return get_env(self.env_name).scripted[name](seat, *space, rng)

    # --- one step ---------------------------------------------------------------------------
    def _step(self, phase: Phase) -> None:
        actions: list[dict] = [{} for _ in range(self.n_envs)]
        for lrn in self.active:
            seat = self.learner_seat[lrn.name]
            for k, a in enumerate(lrn.act()):
                actions[k][seat] = a
        for seat, (predictor, frames) in self.drivers.items():
            batch_actions, _ = predictor.predict(self._view(seat, frames), deterministic=self.deterministic)
            for k, a in enumerate(batch_actions):
                actions[k][seat] = a
        self.obs, rewards, ended, truncated, infos = self.games.step(actions)
        ended_mask = np.asarray(ended, dtype=bool)
        terminal_views = self._advance_frames(ended_mask, infos)
        for predictor, _ in self.drivers.values():
            if isinstance(predictor, RecurrentActor):
                predictor.start(np.flatnonzero(ended_mask).tolist())
        self.state.env_steps += self.n_envs
        self.state.phase_steps += self.n_envs
        self.state.episodes += sum(ended)
        for k, rw in enumerate(rewards):
            returns = self.episode_returns[k]
            for seat, r in rw.items():
                returns[seat] = returns.get(seat, 0.0) + r
            self.episode_lengths[k] += 1
            if ended[k]:  # credit the episode to whoever learns from each seat now
                for lrn in self.active:
                    ep = {"r": returns.get(self.learner_seat[lrn.name], 0.0), "l": self.episode_lengths[k]}
                    lrn.model.ep_info_buffer.append(ep)
                if self.pool is not None and self.opponent_seats and self.active:
                    mine = returns.get(self.learner_seat[self.active[0].name], 0.0)
                    theirs = returns.get(self.opponent_seats[0], 0.0)
                    self.pool.record(1.0 if mine > theirs + 1e-6 else 0.0 if mine < theirs - 1e-6 else 0.5)
                self.episode_returns[k], self.episode_lengths[k] = {}, 0
        updated = False
        for lrn in self.active:
            seat = self.learner_seat[lrn.name]
            if seat in terminal_views:
                terminal = [terminal_views[seat].get(k) for k in range(self.n_envs)]
            else:
                terminal = [info.get("terminal_observation", {}).get(seat) for info in infos]
            r = [rw[seat] for rw in rewards]
            if lrn.record(self._view(seat, self._frames(lrn.name)), r, ended, truncated, terminal):
                updated = True
                for hook in self.on_update:
                    hook(self, lrn)
                self._dump_logs(lrn)
        if self.pool is not None and self.opponent_seats:
            self.pool.maybe_save(self.state.env_steps, {n: self.models[n].policy for n in self.learners})
            if updated and self.slot.pool_drivers:  # one slot for the whole phase: draw between rollouts
                before = (self.pool.last_swap, self.pool.current)
                rng = np.random.default_rng([self.seed, self.state.env_steps])
                self.pool.maybe_swap(self.state.env_steps, rng)
                if (self.pool.last_swap, self.pool.current) != before:
                    self._bind(self.slot, list(self.slot.pool_drivers), rng)
        for hook in self.on_step:
            hook(self)
        self._checkpoint_if_due()
        if len(phase.slots) > 1 and all(
            lrn.rollouts - self.slot_start_rollouts[lrn.name] >= phase.rotation_rollouts for lrn in self.active
        ):
            self._activate(phase, (self.state.slot + 1) % len(phase.slots))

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
        lrn.model.dump_logs(lrn.iteration)

    def _checkpoint_if_due(self, final: bool = False) -> None:
        if self.save_checkpoint is None or self.state.env_steps == self._last_saved:
            return
        due = [s for s in self.checkpoint_steps if s <= self.state.env_steps]
        if due or final:
            self.checkpoint_steps = [s for s in self.checkpoint_steps if s > self.state.env_steps]
            self.save_checkpoint(self)
            self._last_saved = self.state.env_steps
