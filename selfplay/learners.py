"""Learners: SB3 models collecting their own rollouts step by step, fed by the engine.

SB3's ``collect_rollouts`` steps its own env. A :class:`Learner` does the same
work one step at a time for one seat of K game copies the engine steps:
``policy(obs)`` for actions, values and log-probs, ``rollout_buffer.add``,
timeout bootstrapping, GAE, then the model's own ``train()`` (here or in a
worker process: :mod:`selfplay.updates`). Given the same data it leaves the
same parameters as the model's own ``learn`` (test_engine checks it).
:class:`RecurrentLearner` does sb3-contrib's recurrent version, carrying the
LSTM states, and :class:`SkillLearner` HSL's, choosing skills; :class:`RewardScaler`
is VecNormalize's reward scaling for one seat.

SB3's ``train()`` shuffles its minibatches with NumPy's global generator. Each
learner keeps its own stream of it (``rng_state``), swapped in around its
``train()``, so a learner's updates never depend on which other learners
updated before it, or in which process.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any, cast

import numpy as np
import torch
from gymnasium import spaces
from sb3_contrib.common.recurrent.buffers import RecurrentRolloutBuffer
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.common.utils import obs_as_tensor

from selfplay import sb3_internals
from selfplay.exploration import Explorer
from selfplay.skills import SkillPolicy, SkillTrack

REWARD_CLIP = 10.0  # scaled rewards are clipped to +-this (VecNormalize's clip_reward)


class RewardScaler:
    """Divides rewards by the running std of the discounted return, as SB3's VecNormalize does.

    :param n_envs: game copies; each keeps its own discounted return
    :param gamma: discount factor of that return (the model's ``gamma``)
    :param state: running statistics to resume from, as :meth:`state` returns them (``mean``, ``var``, ``count``);
        None: fresh ones
    """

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
        """The running statistics, as a checkpoint's ``state.json`` stores them (``state=`` restores them)."""
        return {"mean": float(self.rms.mean), "var": float(self.rms.var), "count": float(self.rms.count)}


class CloneAnchor:
    """The KL a learner pays towards the clone it started from, in its reward (RLHF's KL penalty, Ziegler et al.
    2019): each step's scaled reward less ``w (log pi(a|s) - log pi_clone(a|s))`` for the action taken, whose
    expectation is ``w KL(pi || pi_clone)``.

    :param policy: the clone's policy, on the learner's device; only its action distribution is read
    :param start: the weight ``w`` at the learner's first sample (``PPOConfig.clone_kl``), in scaled-reward units
        per step
    :param end: the weight from ``steps`` on (``clone_kl_end``)
    :param steps: samples over which the weight moves linearly from ``start`` to ``end`` (``clone_kl_steps``),
        counted as the model's ``num_timesteps``: summed over the copies, and kept by a checkpoint; 0 keeps ``start``
    """

    def __init__(self, policy, start: float, end: float, steps: int):
        self.policy, self.start, self.end, self.steps = policy, start, end, steps
        self.kl: list[float] = []
        """This rollout's per-step log-ratios (logged as clone/kl at the update)."""

    def weight(self, samples: int) -> float:
        """The KL weight after ``samples`` env steps of the learner: from ``start`` to ``end`` linearly over ``steps``,
        then ``end``.

        :param samples: the learner's samples so far (its model's ``num_timesteps``)
        """
        if self.steps <= 0 or samples >= self.steps:
            return self.end if self.steps > 0 else self.start
        return self.start + (self.end - self.start) * samples / self.steps

    def penalty(self, obs: np.ndarray, actions: np.ndarray, log_probs: torch.Tensor, samples: int) -> np.ndarray:
        """Per copy: the weight times the log-ratio of the taken actions.

        :param obs: the K copies' observations, as the learner's policy saw them, (K, ...)
        :param actions: the actions the learner sampled, before any clipping to a Box's bounds
        :param log_probs: the learner's own log-probabilities of those actions, a (K,) tensor
        :param samples: the learner's samples so far, which set the weight (:meth:`weight`)
        :return: (K,) float32, to subtract from the scaled rewards
        """
        with torch.no_grad():
            x = obs_as_tensor(obs, self.policy.device)
            taken = torch.as_tensor(actions, device=self.policy.device)
            clone = self.policy.get_distribution(x).log_prob(taken)
            ratio = (log_probs.flatten() - clone.flatten()).cpu().numpy()
        self.kl.append(float(ratio.mean()))
        return (self.weight(samples) * ratio).astype(np.float32)

    def log(self, logger, samples: int) -> None:
        """Record this rollout's mean KL to the clone and the weight in the model's logger.

        :param logger: the model's SB3 ``Logger``: ``clone/kl`` (where the rollout has steps) and
            ``clone/kl_weight``; the rollout's log-ratios are cleared after
        :param samples: the learner's samples so far, for the weight
        """
        if self.kl:
            logger.record("clone/kl", float(np.mean(self.kl)))
        logger.record("clone/kl_weight", self.weight(samples))
        self.kl = []


class Learner:
    """A policy learning from one seat in each of K game copies through its SB3 model.

    Each step: :meth:`act` on the current observations, then :meth:`record`
    with what the games returned; :meth:`begin` starts a rollout afresh.

    :param name: the policy's name in the run (in messages)
    :param model: its SB3 on-policy model (PPO, or a subclass), whose rollout buffer holds ``n_steps`` steps of
        ``n_envs`` copies
    :param n_envs: K, the game copies the seat is played in
    :param total_timesteps: the run's budget in samples (env steps summed over the copies), which SB3's
        learning-rate and clip-range schedules run over
    :param scaler: divides the seat's rewards (VecNormalize's reward scaling); None: the game's rewards as they are
    :param seed: seeds this learner's stream of NumPy's global generator, which ``train()`` shuffles with; None:
        the global generator's current state
    :param anchor: the KL it pays towards the clone it started from (runs whose ``--init`` is an imitation run);
        None: none
    :param explorer: its exploration schedules and counts (:mod:`selfplay.exploration`); None: plain PPO
    """

    def __init__(
        self,
        name: str,
        model: OnPolicyAlgorithm,
        n_envs: int,
        total_timesteps: int,
        scaler: RewardScaler | None = None,
        seed: int | None = None,
        anchor: CloneAnchor | None = None,
        explorer: Explorer | None = None,
    ):
        self.name, self.model, self.n_envs = name, model, n_envs
        self.scaler = scaler
        self.anchor = anchor
        self.explorer = explorer
        self.rng_state = np.random.RandomState(seed).get_state(legacy=False) if seed is not None else _global_state()
        """This learner's stream of NumPy's global generator, which SB3's ``train()`` shuffles with (``seed``
        None: the global generator's current state, where SB3's own ``learn`` would continue from)."""
        self.buffer = model.rollout_buffer
        self.discrete = isinstance(model.action_space, spaces.Discrete)
        self.low = getattr(model.action_space, "low", None)
        self.high = getattr(model.action_space, "high", None)
        sb3_internals.setup_learn(model, total_timesteps)
        self.rollouts = 0
        self.iteration = 0
        self.obs = np.empty(0)
        """The K copies' current observations of the seat, as the policy sees them (set by :meth:`begin`)."""
        self.episode_starts = np.ones(n_envs, dtype=bool)
        self.actions = np.empty(0)
        """The last :meth:`act`'s actions; its values and log-probs follow, all stored by :meth:`record`."""
        self.values = torch.empty(0)
        self.log_probs = torch.empty(0)

    def begin(self, obs: np.ndarray) -> None:
        """Start a fresh rollout from ``obs`` (K, ...); a partial one is dropped.

        :param obs: the K copies' current observations of the seat, as the policy sees them
            (:meth:`~selfplay.acting.Actors.view`)
        """
        self.buffer.reset()
        self.restart(obs)
        if self.explorer is not None:
            self.explorer.start_rollout(self.model)

    def restart(self, obs: np.ndarray) -> None:
        """New episodes in every copy, starting from ``obs``; the rollout in progress goes on.

        :param obs: the K copies' first observations of the seat, as the policy sees them, (K, ...)
        """
        self.obs = obs
        self.episode_starts = np.ones(self.n_envs, dtype=bool)
        self.model.policy.set_training_mode(False)

    def rollout_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The rollout in progress, for a checkpoint: the buffer's filled rows (arrays, by field) and the counters
        (plain JSON); :meth:`restore_rollout` puts both back."""
        pos = self.buffer.pos
        arrays = {}
        for key, value in vars(self.buffer).items():
            if isinstance(value, np.ndarray) and value.shape[:1] == (self.buffer.buffer_size,):
                arrays[key] = value[:pos]
            elif isinstance(value, dict):  # a dict observation space's buffer
                arrays |= {f"{key}/{k}": v[:pos] for k, v in value.items() if isinstance(v, np.ndarray)}
        kl = self.anchor.kl if self.anchor is not None else []
        counters = {"pos": pos, "rollouts": self.rollouts, "iteration": self.iteration, "clone_kl": list(kl)}
        if self.explorer is not None:
            counters["exploration"] = self.explorer.state()
        return arrays, counters

    def restore_rollout(self, arrays: dict[str, np.ndarray], counters: dict[str, Any]) -> None:
        """Continue the rollout :meth:`rollout_state` saved (then :meth:`restart` from the games' observations).

        :param arrays: the buffer's filled rows by field, as :meth:`rollout_state` gave them (a dict observation's
            as ``FIELD/KEY``); ValueError where they do not fit this learner's buffer
        :param counters: ``pos``, ``rollouts``, ``iteration``, ``clone_kl`` (and ``exploration`` for a learner that
            explores), as :meth:`rollout_state` gave them
        """
        self.buffer.reset()
        pos = int(counters["pos"])
        for key, rows in arrays.items():
            field, _, item = key.partition("/")
            target = getattr(self.buffer, field)
            target = target[item] if item else target
            if target.shape[1:] != rows.shape[1:] or len(rows) != pos:
                raise ValueError(f"{self.name}'s saved rollout does not fit its buffer ({key}: {rows.shape})")
            target[:pos] = rows
        self.buffer.pos, self.buffer.full = pos, False
        self.rollouts, self.iteration = int(counters["rollouts"]), int(counters["iteration"])
        if self.anchor is not None:
            self.anchor.kl = [float(x) for x in counters["clone_kl"]]
        if self.explorer is not None:
            if "exploration" in counters:
                self.explorer.restore(counters["exploration"], self.model)
            else:  # saved before the run explored: the rollout starts its schedules here
                self.explorer.start_rollout(self.model)

    def act(self) -> np.ndarray:
        """The policy's actions for the current observations, clipped to a Box action space."""
        with torch.no_grad():
            actions = self._forward(obs_as_tensor(self.obs, self.model.device))
        return self.take(actions)

    def take(self, actions: torch.Tensor, values: torch.Tensor | None = None, log_probs: torch.Tensor | None = None):
        """Keep actions (and their values and log-probs) computed for this learner elsewhere, as :meth:`act` does
        (:class:`selfplay.fused_ppo.FusedActor`); returns them as the game takes them.

        :param actions: the actions sampled for the K copies, a tensor, (K,) or (K, action dims)
        :param values: the critic's values of the current observations, kept for :meth:`record` with
            ``log_probs``; None (or ``log_probs`` None) keeps the ones from before
        :param log_probs: the actions' log-probabilities under the policy
        :return: the actions as a NumPy array, clipped to a Box action space's bounds (the buffer keeps them
            unclipped)
        """
        if values is not None and log_probs is not None:
            self.values, self.log_probs = values, log_probs
        self.actions = actions.cpu().numpy()
        if self.explorer is not None:
            self.explorer.observe(self.actions)
        if self.low is not None:
            return np.clip(self.actions, self.low, self.high)
        return self.actions

    def record(self, obs, rewards, ended, truncated, terminal_obs) -> bool:
        """Store one step. Returns True when the rollout is complete: then :meth:`update` (or an
        :class:`~selfplay.updates.UpdatePool`) must train on it before the next :meth:`act`.

        :param obs: the K copies' next observations of the seat, as the policy sees them (a new episode's first
            where one ended)
        :param rewards: the seat's rewards of the step, one per copy, as the game gives them (scaled here)
        :param ended: per copy, whether its episode ended at this step, by termination or truncation
        :param truncated: per copy, whether it ended by a time limit: that copy's reward is bootstrapped with the
            value of its ``terminal_obs``
        :param terminal_obs: per copy, the seat's last observation of an ended episode, as the policy sees it
            (None elsewhere); read only where ``truncated``
        """
        rewards = np.asarray(rewards, dtype=np.float32)
        if self.scaler is not None:
            rewards = self.scaler(rewards, ended)
        if self.anchor is not None:
            seen, log_probs = self._anchor_inputs()
            rewards = rewards - self.anchor.penalty(seen, self.actions, log_probs, self.model.num_timesteps)
        rewards = rewards + self._intrinsic_rewards()
        for k in np.flatnonzero(truncated).tolist():  # a time limit is not a terminal state: bootstrap (SB3 issue 633)
            t_obs = self.model.policy.obs_to_tensor(terminal_obs[k])[0]
            with torch.no_grad():
                rewards[k] += self.model.gamma * float(self._terminal_value(k, t_obs))
        actions = self.actions.reshape(-1, 1) if self.discrete else self.actions
        self._add(actions, rewards)
        self.model.num_timesteps += self.n_envs
        self.obs, self.episode_starts = obs, np.asarray(ended, dtype=bool)
        return self.buffer.full

    def add_episode(self, reward: float, length: int) -> None:
        """Count a finished episode of the seat in the model's statistics (rollout/ep_rew_mean, ep_len_mean).

        :param reward: the seat's return in the episode: the game's rewards summed, unscaled
        :param length: the episode's length in env steps of its copy
        """
        assert self.model.ep_info_buffer is not None  # made by setup_learn
        self.model.ep_info_buffer.append({"r": reward, "l": length})

    def mean_reward(self) -> float | None:
        """Mean return of the model's recent episodes (None before the first one ends)."""
        buf = self.model.ep_info_buffer
        return float(np.mean([e["r"] for e in buf])) if buf else None

    def update(self) -> None:
        """Train on the complete rollout here: :meth:`prepare_update`, ``train()``, :meth:`finish_update`."""
        self.prepare_update()
        self.train()
        self.finish_update()

    def prepare_update(self) -> None:
        """GAE from the values of the observations after the rollout; the schedules move on, as SB3's learn does."""
        with torch.no_grad():
            last_values = self._values(obs_as_tensor(self.obs, self.model.device))
        self.buffer.compute_returns_and_advantage(last_values=last_values, dones=self.episode_starts)
        sb3_internals.update_progress_remaining(self.model)
        if self.anchor is not None:
            self.anchor.log(self.model.logger, self.model.num_timesteps)
        if self.explorer is not None:
            self.explorer.log(self.model.logger)

    def train(self) -> None:
        """The model's own ``train()`` on the prepared buffer, shuffling with this learner's stream."""
        self.rng_state = train_with_rng(self.model, self.rng_state)

    def finish_update(self) -> None:
        """Count the update and start the next rollout."""
        self.rollouts += 1
        self.iteration += 1
        self.buffer.reset()
        self.model.policy.set_training_mode(False)
        if self.explorer is not None:
            self.explorer.start_rollout(self.model)

    def _forward(self, obs: PyTorchObs) -> torch.Tensor:
        """The policy's actions for ``obs``; keeps the values and log-probs the buffer stores with them."""
        actions, self.values, self.log_probs = self.model.policy(obs)
        return actions

    def _anchor_inputs(self) -> tuple[np.ndarray, torch.Tensor]:
        """The current observations as the clone of :class:`CloneAnchor` sees them, and the log-probabilities of
        the actions taken that its KL compares with the clone's."""
        return self.obs, self.log_probs

    def _intrinsic_rewards(self) -> np.ndarray | float:
        """Rewards of the step's own making, added to the scaled ones before GAE (none for plain PPO)."""
        return 0.0

    def _terminal_value(self, k: int, t_obs: PyTorchObs) -> torch.Tensor:
        return self.model.policy.predict_values(t_obs)[0, 0]

    def _add(self, actions: np.ndarray, rewards: np.ndarray) -> None:
        self.buffer.add(self.obs, actions, rewards, self.episode_starts, self.values, self.log_probs)

    def _values(self, obs: PyTorchObs) -> torch.Tensor:
        return self.model.policy.predict_values(obs)


class RecurrentLearner(Learner):
    """A RecurrentPPO policy learning from one seat in K copies: sb3-contrib's ``collect_rollouts`` step by step.

    ``lstm_states`` are the actor's and critic's (h, c), each (layers, K, hidden),
    before the current step; the buffer stores them with every sample.
    ``next_states`` are the states after it, from the last :meth:`act`.

    :param name: as for :class:`Learner`
    :param model: an sb3-contrib ``RecurrentPPO`` model (its policy a ``RecurrentActorCriticPolicy``)
    :param n_envs: K, the game copies; the LSTM states hold one row per copy
    :param total_timesteps: as for :class:`Learner`
    :param scaler: as for :class:`Learner`
    :param seed: as for :class:`Learner`
    :param anchor: as for :class:`Learner`
    :param explorer: as for :class:`Learner`
    """

    def __init__(
        self,
        name: str,
        model,
        n_envs: int,
        total_timesteps: int,
        scaler: RewardScaler | None = None,
        seed: int | None = None,
        anchor: CloneAnchor | None = None,
        explorer: Explorer | None = None,
    ):
        super().__init__(name, model, n_envs, total_timesteps, scaler, seed, anchor, explorer)
        self.lstm_states = self._zero_states()
        self.next_states = self.lstm_states

    @property
    def policy(self) -> RecurrentActorCriticPolicy:
        """The model's policy as the type it is (RecurrentPPO declares SB3's base ``ActorCriticPolicy``)."""
        return cast(RecurrentActorCriticPolicy, self.model.policy)

    def begin(self, obs: np.ndarray) -> None:
        """Start a fresh rollout from ``obs`` (K, ...), the LSTM states at zeros.

        :param obs: the K copies' current observations of the seat, as the policy sees them
        """
        super().begin(obs)
        # The states are zeros already, so an episode-start flag would change nothing but make sb3-contrib's
        # train() step the rollout's first sequence through the LSTM one sample at a time (GAE never reads it).
        self.episode_starts = np.zeros(self.n_envs, dtype=bool)

    def restart(self, obs: np.ndarray) -> None:
        """New episodes in every copy from ``obs``, the LSTM states at zeros; the rollout in progress goes on.

        :param obs: the K copies' first observations of the seat, as the policy sees them, (K, ...)
        """
        super().restart(obs)  # mid-rollout the start flags stay: they split the rollout's sequences there
        self.lstm_states = self._zero_states()

    def _zero_states(self) -> RNNStates:
        lstm = self.policy.lstm_actor
        zeros = lambda: torch.zeros(lstm.num_layers, self.n_envs, lstm.hidden_size, device=self.model.device)  # noqa: E731
        return RNNStates((zeros(), zeros()), (zeros(), zeros()))

    def _starts(self) -> torch.Tensor:
        return torch.tensor(self.episode_starts, dtype=torch.float32, device=self.model.device)

    def _forward(self, obs: PyTorchObs) -> torch.Tensor:
        actions, self.values, self.log_probs, self.next_states = self.policy(obs, self.lstm_states, self._starts())
        return actions

    def _terminal_value(self, k: int, t_obs: PyTorchObs) -> torch.Tensor:
        vf = self.next_states.vf  # the critic's state after the episode's last observation
        state = (vf[0][:, k : k + 1].contiguous(), vf[1][:, k : k + 1].contiguous())
        no_start = torch.zeros(1, dtype=torch.float32, device=self.model.device)
        # sb3-contrib types obs as a Tensor only, though its policies take dict observations as well
        return self.policy.predict_values(t_obs, state, no_start)[0, 0]  # type: ignore[arg-type]

    def _add(self, actions: np.ndarray, rewards: np.ndarray) -> None:
        buffer = cast(RecurrentRolloutBuffer, self.buffer)  # RecurrentPPO declares SB3's base RolloutBuffer
        buffer.add(
            self.obs, actions, rewards, self.episode_starts, self.values, self.log_probs, lstm_states=self.lstm_states
        )
        self.lstm_states = self.next_states

    def _values(self, obs: PyTorchObs) -> torch.Tensor:
        # sb3-contrib types obs as a Tensor only (dicts too at runtime) and RNNStates' fields as tuple[Tensor, ...]
        return self.policy.predict_values(obs, self.lstm_states.vf, self._starts())  # type: ignore[arg-type]


class SkillLearner(Learner):
    """A :class:`~selfplay.skills.SkillPolicy` learning from one seat in K copies: the selector chooses each
    copy's skill every k steps of its episodes, the buffer stores the views ``[o_t | one-hot z | d]``, and each
    step's reward gets HSL's intrinsic terms (:mod:`selfplay.skills`) after the reward scaling.

    The observations the engine gives (:meth:`begin`, :meth:`restart`, :meth:`record`) are the seat's own; the
    learner makes the views. Every restart is a new episode in every copy, so the skills need no saving.

    :param args: as for :class:`Learner` (its model's policy a SkillPolicy, its algorithm
        :class:`~selfplay.skills.SkillPPO` or :class:`~selfplay.skills.SkillPPOKLPenalty`)
    :param kwargs: as for :class:`Learner`
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.track = SkillTrack(self.policy.period)
        self.copies = list(range(self.n_envs))
        self.stats: dict[str, list[float]] = {"r_m": [], "r_s": []}
        """This rollout's mean intrinsic rewards per step (logged as skills/... at the update)."""

    @property
    def policy(self) -> SkillPolicy:
        """The model's policy as the type it is."""
        return cast(SkillPolicy, self.model.policy)

    def restart(self, obs: np.ndarray) -> None:
        """New episodes in every copy from the seat's observations ``obs``: skills are chosen on the next step.

        :param obs: the K copies' first observations of the seat, (K, ...)
        """
        super().restart(obs)
        self.track.start(self.copies)

    def act(self) -> np.ndarray:
        """The skills due, then the policy's actions for the views, clipped to a Box action space."""
        self.obs = self.track.choose(self.policy, self.obs, self.copies, deterministic=False)
        return super().act()

    def record(self, obs, rewards, ended, truncated, terminal_obs) -> bool:
        """As :meth:`Learner.record`, from the seat's own observations; an ended copy's skill ends with it.

        :param obs: the K copies' next observations of the seat
        :param rewards: the seat's rewards of the step, as the game gives them
        :param ended: per copy, whether its episode ended at this step
        :param truncated: per copy, whether it ended by a time limit (its terminal value is bootstrapped)
        :param terminal_obs: per copy, the seat's last observation of an ended episode (None elsewhere)
        """
        terminal = [self._next_view(t[None], [k])[0] if t is not None else None for k, t in enumerate(terminal_obs)]
        full = super().record(obs, rewards, ended, truncated, terminal)
        self.track.start(np.flatnonzero(ended).tolist())
        return full

    def _next_view(self, obs: np.ndarray, copies: list[int]) -> np.ndarray:
        """The views of ``obs`` as the next step would start: the skills in force, ``d`` where a choice is due
        (where the critic does not see the skill, so it needs no guess of the next one)."""
        return self.track.view(obs, copies, self.track.due(copies), self.policy.skills)

    def _values(self, obs: PyTorchObs) -> torch.Tensor:
        assert isinstance(obs, torch.Tensor)
        view = self._next_view(obs.cpu().numpy(), self.copies)
        return self.policy.predict_values(obs_as_tensor(view, self.model.device))

    def _anchor_inputs(self) -> tuple[np.ndarray, torch.Tensor]:
        """The seat's own observations and the actor's log-probabilities (the joint ones less the selector's):
        the clone chose no skills."""
        with torch.no_grad():
            selection = self.policy.selection_log_prob(torch.as_tensor(self.obs, device=self.model.device))
        return self.obs[:, : self.policy.features_extractor.obs_dim], self.log_probs - selection

    def _intrinsic_rewards(self) -> np.ndarray:
        with torch.no_grad():
            view = torch.as_tensor(self.obs, device=self.model.device)
            r_m, r_s = self.policy.intrinsic_rewards(view, torch.as_tensor(self.actions, device=self.model.device))
        model = cast(Any, self.model)
        self.stats["r_m"].append(float(r_m.mean()))
        self.stats["r_s"].append(float(r_s.mean()))
        return (model.skill_beta_m * r_m + model.skill_beta_s * r_s).cpu().numpy().astype(np.float32)

    def rollout_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """As :meth:`Learner.rollout_state`, with the rollout's intrinsic rewards so far (``skill_stats``)."""
        arrays, counters = super().rollout_state()
        return arrays, counters | {"skill_stats": {k: list(v) for k, v in self.stats.items()}}

    def restore_rollout(self, arrays: dict[str, np.ndarray], counters: dict[str, Any]) -> None:
        """As :meth:`Learner.restore_rollout`, with the intrinsic rewards so far.

        :param arrays: the buffer's filled rows by field
        :param counters: as :meth:`rollout_state` gave them
        """
        super().restore_rollout(arrays, counters)
        saved = counters.get("skill_stats", {})
        self.stats = {k: [float(x) for x in saved.get(k, [])] for k in self.stats}

    def prepare_update(self) -> None:
        """As :meth:`Learner.prepare_update`, logging the rollout's intrinsic rewards and each skill's share of its
        steps (``skills/r_m``, ``skills/r_s``, ``skills/share_Z``)."""
        super().prepare_update()
        logger, n = self.model.logger, self.policy.skills
        for key, values in self.stats.items():
            if values:
                logger.record(f"skills/{key}", float(np.mean(values)))
            values.clear()
        extractor = self.policy.features_extractor
        filled = self.buffer.observations[: self.buffer.pos].reshape(-1, self.buffer.obs_shape[0])
        skills = filled[:, extractor.obs_dim : extractor.obs_dim + n].argmax(axis=1)
        for z, count in enumerate(np.bincount(skills, minlength=n).tolist()):
            logger.record(f"skills/share_{z}", count / max(len(skills), 1))


@contextlib.contextmanager
def unchecked_distributions() -> Iterator[None]:
    """Skip torch.distributions' argument checks (support and sample validation) inside: the same numbers, about
    a sixth less time per action and per minibatch for SB3's small policies."""
    before = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(False)
    try:
        yield
    finally:
        torch.distributions.Distribution.set_default_validate_args(before)


def _global_state() -> dict:
    return np.random.get_state(legacy=False)


def train_with_rng(model: OnPolicyAlgorithm, rng_state: dict) -> dict:
    """``model.train()`` with NumPy's global generator at ``rng_state``; returns the generator's state after it
    (the global state itself is left as it was).

    :param model: an SB3 on-policy model whose rollout is complete and prepared (:meth:`Learner.prepare_update`)
    :param rng_state: a state of NumPy's global generator, as ``np.random.get_state(legacy=False)`` gives it
    """
    outer = _global_state()
    np.random.set_state(rng_state)
    try:
        model.train()
        return _global_state()
    finally:
        np.random.set_state(outer)


def make_learner(
    name: str,
    model,
    n_envs: int,
    total_timesteps: int,
    scaler: RewardScaler | None = None,
    seed: int | None = None,
    anchor: CloneAnchor | None = None,
    explorer: Explorer | None = None,
) -> Learner:
    """The learner for ``model``: a :class:`RecurrentLearner` for sb3-contrib's recurrent policies, else a plain one.

    :param name: the policy's name in the run (in messages)
    :param model: its SB3 or sb3-contrib on-policy model
    :param n_envs: K, the game copies the seat is played in
    :param total_timesteps: the run's budget in samples (env steps summed over the copies)
    :param scaler: divides the seat's rewards; None: unscaled
    :param seed: seeds the learner's NumPy stream for ``train()``; None: the global generator's current state
    :param anchor: the KL it pays towards the clone it started from; None: none
    :param explorer: its exploration schedules and counts; None: plain PPO
    """
    kind: type[Learner] = Learner
    if isinstance(model.policy, RecurrentActorCriticPolicy):
        kind = RecurrentLearner
    elif isinstance(model.policy, SkillPolicy):
        kind = SkillLearner
    return kind(name, model, n_envs, total_timesteps, scaler, seed, anchor, explorer)
