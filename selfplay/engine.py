"""The one training loop behind every paradigm.

SB3's ``learn()`` owns its env loop, so several policies cannot learn from the
same game steps through it. This loop steps K copies of a multi-agent game
and, for every learning policy, does what SB3's ``collect_rollouts`` does with
that policy's own SB3 objects: ``policy(obs)`` for actions, values and
log-probs, ``rollout_buffer.add``, timeout bootstrapping, GAE, then the
model's own ``train()`` and ``dump_logs()``. Everything else (drivers, slot
rotation, checkpoints) is read from the :class:`~selfplay.paradigms.Paradigm`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.utils import obs_as_tensor

from selfplay.games import GameFactory, make_games
from selfplay.paradigms import Paradigm, Phase, Slot
from selfplay.policies import snapshot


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
                rewards[k] += self.model.gamma * float(self.model.policy.predict_values(t_obs)[0, 0])
        actions = self.actions.reshape(-1, 1) if self.discrete else self.actions
        self.buffer.add(self.obs, actions, rewards, self.episode_starts, self.values, self.log_probs)
        self.model.num_timesteps += self.n_envs
        self.obs, self.episode_starts = obs, np.asarray(ended, dtype=bool)
        if not self.buffer.full:
            return False
        with torch.no_grad():
            last_values = self.model.policy.predict_values(obs_as_tensor(obs, self.model.device))
        self.buffer.compute_returns_and_advantage(last_values=last_values, dones=self.episode_starts)
        self.model._update_current_progress_remaining(self.model.num_timesteps, self.model._total_timesteps)
        self.model.train()
        self.rollouts += 1
        self.iteration += 1
        self.buffer.reset()
        self.model.policy.set_training_mode(False)
        return True

    def mean_reward(self) -> float | None:
        buf = self.model.ep_info_buffer
        return float(np.mean([e["r"] for e in buf])) if buf else None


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
    """An :class:`~selfplay.pool.OpponentPool` drawing the ``snapshot:`` drivers (None: latest weights)."""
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
            name: Learner(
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
            self.episode_returns: list[dict[str, float]] = [{} for _ in range(self.n_envs)]
            self.episode_lengths = [0] * self.n_envs
            self._activate(phase, self.state.slot)
            while self.state.phase_steps < phase.steps:
                self._step(phase)
        finally:
            self.games.close()

    def _activate(self, phase: Phase, slot_index: int) -> None:
        """Make ``slot_index`` the active slot: bind drivers, refresh snapshots, start rollouts."""
        self.state.slot = slot_index
        slot: Slot = phase.slots[slot_index]
        self.slot = slot
        self.active = [self.learners[name] for name in slot.learners]
        self.learner_seat: dict[str, str] = {}
        self.actors: list[tuple[str, Any]] = []  # (seat, predictor) for every non-learning seat
        snapshots: dict[str, Any] = {}
        rng = np.random.default_rng([self.seed, self.state.env_steps])
        opponent = self.pool.maybe_swap(self.state.env_steps, rng) if self.pool is not None else None
        weights = self.pool.weights(opponent) if opponent is not None else {}
        self.snapshot_seats = [s for s, d in slot.drivers.items() if d.startswith("snapshot:")]
        from envs.registry import get_env

        entry = get_env(self.env_name)
        for seat, driver in slot.drivers.items():
            kind, _, name = driver.partition(":")
            if kind == "policy" and name in slot.learners:
                self.learner_seat[name] = seat
            elif kind == "policy":
                self.actors.append((seat, self.models[name].policy))
            elif kind == "snapshot":
                if name not in snapshots:
                    snapshots[name] = snapshot(self.models[name].policy)  # the latest weights...
                    if name in weights:  # ...or the pool's pick
                        snapshots[name].load_state_dict(weights[name])
                self.actors.append((seat, snapshots[name]))
            else:
                space = self.games.observation_spaces[seat], self.games.action_spaces[seat]
                self.actors.append((seat, entry.scripted[driver](seat, *space, rng)))
        for seat in sorted(set(self.games.seats) - set(slot.drivers)):  # seats the paradigm leaves out idle
            space = self.games.observation_spaces[seat], self.games.action_spaces[seat]
            self.actors.append((seat, entry.scripted["noop"](seat, *space, rng)))
        self.deterministic = phase.deterministic_opponents
        self.slot_start_rollouts = {lrn.name: lrn.rollouts for lrn in self.active}
        for lrn in self.active:
            lrn.begin(self._batch(self.learner_seat[lrn.name], self.obs))

    def _batch(self, seat: str, obs: list[dict]) -> np.ndarray:
        return np.stack([o[seat] for o in obs])

    def _step(self, phase: Phase) -> None:
        actions: list[dict] = [{} for _ in range(self.n_envs)]
        for lrn in self.active:
            seat = self.learner_seat[lrn.name]
            for k, a in enumerate(lrn.act()):
                actions[k][seat] = a
        for seat, predictor in self.actors:
            batch_actions, _ = predictor.predict(self._batch(seat, self.obs), deterministic=self.deterministic)
            for k, a in enumerate(batch_actions):
                actions[k][seat] = a
        self.obs, rewards, ended, truncated, infos = self.games.step(actions)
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
                if self.pool is not None and self.snapshot_seats and self.active:
                    mine = returns.get(self.learner_seat[self.active[0].name], 0.0)
                    theirs = returns.get(self.snapshot_seats[0], 0.0)
                    self.pool.record(1.0 if mine > theirs + 1e-6 else 0.0 if mine < theirs - 1e-6 else 0.5)
                self.episode_returns[k], self.episode_lengths[k] = {}, 0
        for lrn in self.active:
            seat = self.learner_seat[lrn.name]
            terminal = [info.get("terminal_observation", {}).get(seat) for info in infos]
            r = [rw[seat] for rw in rewards]
            if lrn.record(self._batch(seat, self.obs), r, ended, truncated, terminal):
                for hook in self.on_update:
                    hook(self, lrn)
                self._dump_logs(lrn)
        if self.pool is not None and self.snapshot_seats:
            self.pool.maybe_save(self.state.env_steps, {n: m.policy for n, m in self.models.items()})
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
