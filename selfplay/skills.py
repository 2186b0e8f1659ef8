"""Heterogeneous skills (seed 001, "Heterogeneous Skill Learning", HSL): a skill-conditioned PPO policy, a
selector that picks a skill every ``k`` env steps, and a discriminator whose intrinsic reward keeps the skills
apart.

Seed 001 builds HSL on QMIX; here it is an SB3 policy, a loss term and a reward term of PPO:

- **What the policy sees.** ``[o_t | one-hot z | d]``: the seat's observation, the skill in force and ``d``, 1 on
  a step where the selector chose that skill. :class:`SkillTrack` keeps every stream's skill and the steps it still
  runs; because every sample carries its skill, PPO's shuffled minibatches train it exactly (as LOSI's window).
- **Skills.** M learned embeddings ``e_z`` (``SKILL_DIM``); the actor reads ``[o_t, e_z, d]``. The critic reads
  the same but with ``e_z`` zeroed where ``d`` is 1: at a decision step the skill is part of the action, so the
  baseline must not see it (a baseline that depends on the action would cancel the selector's advantage).
- **The selector.** ``softmax(MLP(o) E^T)``, E the embedding matrix (seed 001's ``o_latent`` times
  ``z_latent``), sampled every ``k`` steps of an episode from its first; greedy acting takes its argmax (seed
  001's execution mode). It is trained by PPO itself: at decision steps the log-probability the rollout stores
  and the update optimises is the joint ``log pi_sel(z|o) + log pi(a|o,z)``. Seed 001's selector has its own
  TD loss over the k steps' summed reward (eq. 3); with PPO the advantage of the decision step carries the same
  k-step return.
- **The discriminator.** ``q(z | o, a)``, an MLP trained by cross-entropy on every minibatch (its gradients
  clipped apart from PPO's, so it never scales PPO's step). Each step's reward gets, after the reward scaling
  (:class:`selfplay.learners.RewardScaler`) and before GAE, ``beta_m r_m + beta_s r_s`` with eq. 7's lower bound
  per sample, ``r_m = log q(z|o,a) - log pi(a|o,z) + log M`` (uniform skill prior; seed 001's eq. 8 prints the
  signs of its two log terms the other way round from eq. 7, whose intent, a bonus for skills the discriminator
  tells apart, is what is implemented), and at decision steps ``r_s = -log pi_sel(z|o)``, seed 001's selector
  entropy reward (its expectation is the selector's entropy; as a reward, its policy gradient is the entropy's).
- **The ablation** ``random_skill``: the selector replaced by a uniform draw every k steps (seed 001's
  "HSL Random Skill"); greedy acting then draws from a generator seeded by the observation, so tournaments stay
  reproducible whatever their batching.

Seed 001's skill auto-encoder (eq. 2) is not implemented: the embeddings are learned end to end by PPO.

Checkpoints stay SB3 zips: embeddings, selector and discriminator are parameters of the policy's
``state_dict``, and :func:`selfplay.checkpoints.load_policy` rebuilds the network from run.json. Hand-written
because no maintained library offers skill discovery inside SB3's PPO.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Hashable, Iterable
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, MlpExtractor

from selfplay.ppo_klpen import PPOKLPenalty

SKILL_DIM = 16  # size of a skill's embedding e_z
SELECTOR_HIDDEN = 64  # units of the selector's MLP over o_t
DISCRIMINATOR_HIDDEN = 64  # units of each of the discriminator's two hidden layers


def skill_observation_space(space: spaces.Space, skills: int) -> spaces.Box:
    """What a SkillPolicy observes of a seat observing ``space``: ``[o_t | one-hot z | d]``, float32.

    :param space: the seat's own vector observation space (flattened)
    :param skills: M, the policy's skills
    """
    return spaces.Box(-np.inf, np.inf, (int(np.prod(space.shape or ())) + skills + 1,), dtype=np.float32)


def skill_view(obs: np.ndarray, skills: np.ndarray, deciding: np.ndarray, n_skills: int) -> np.ndarray:
    """``[o_t | one-hot z | d]`` rows (B, D + M + 1) float32.

    :param obs: B observations of the seat, (B, ...)
    :param skills: the B skills in force, integers in [0, M)
    :param deciding: B flags: whether the selector chose the skill on this step
    :param n_skills: M
    """
    flat = np.asarray(obs, dtype=np.float32).reshape(len(obs), -1)
    onehot = np.eye(n_skills, dtype=np.float32)[np.asarray(skills, dtype=np.int64)]
    return np.concatenate([flat, onehot, np.asarray(deciding, np.float32).reshape(-1, 1)], axis=1)


class SkillExtractor(BaseFeaturesExtractor):
    """``[o_t | one-hot z | d]`` -> ``[o_t, e_z, d]``: the skill's learned embedding in place of its index.

    :param observation_space: the policy's view (:func:`skill_observation_space`)
    :param skills: M; what precedes the one-hot and the flag is ``o_t``
    """

    def __init__(self, observation_space: spaces.Box, skills: int):
        self.obs_dim = int(observation_space.shape[0]) - skills - 1
        super().__init__(observation_space, self.obs_dim + SKILL_DIM + 1)
        self.skills = skills
        self.embedding = torch.nn.Parameter(torch.nn.init.orthogonal_(torch.empty(skills, SKILL_DIM)))

    def split(self, view: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(``o_t``, the skill index as a long tensor, ``d``) of a batch of views (B, D + M + 1).

        :param view: policy observations, as :func:`skill_view` makes them
        """
        d = self.obs_dim
        return view[:, :d], view[:, d : d + self.skills].argmax(dim=1), view[:, -1]

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """``[o_t, e_z, d]`` of a batch of views.

        :param observations: (B, D + M + 1) policy observations
        """
        d = self.obs_dim
        embedded = observations[:, d : d + self.skills] @ self.embedding
        return torch.cat([observations[:, :d], embedded, observations[:, -1:]], dim=1)


class SkillMlpExtractor(MlpExtractor):
    """SB3's MlpExtractor whose critic does not see the skill on a decision step (the skill is then part of the
    action being judged).

    :param feature_dim: ``D + SKILL_DIM + 1`` (:class:`SkillExtractor`)
    :param obs_dim: D: the skill's embedding follows the first D features
    :param kwargs: MlpExtractor's ``net_arch``, ``activation_fn``, ``device``
    """

    def __init__(self, feature_dim: int, obs_dim: int, **kwargs: Any):
        super().__init__(feature_dim, **kwargs)
        self.obs_dim = obs_dim

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        """The critic's latent of ``[o_t, (1 - d) e_z, d]``.

        :param features: (B, D + SKILL_DIM + 1) features of :class:`SkillExtractor`
        """
        d = self.obs_dim
        deciding = features[:, -1:]
        masked = torch.cat([features[:, :d], features[:, d:-1] * (1 - deciding), deciding], dim=1)
        return self.value_net(masked)


def _mlp(inputs: int, hidden: list[int], outputs: int) -> torch.nn.Sequential:
    layers: list[torch.nn.Module] = []
    for width in hidden:
        layers += [torch.nn.Linear(inputs, width), torch.nn.Tanh()]
        inputs = width
    return torch.nn.Sequential(*layers, torch.nn.Linear(inputs, outputs))


def encode_actions(actions: torch.Tensor, action_space: spaces.Space) -> torch.Tensor:
    """Actions as the discriminator reads them: one-hot for Discrete, the vector for Box, (B, width) float.

    :param actions: B actions as the rollout buffer holds them ((B,) or (B, 1) indices, or (B, dims) vectors)
    :param action_space: the seat's action space
    """
    if isinstance(action_space, spaces.Discrete):
        index = actions.reshape(-1).long()
        return torch.nn.functional.one_hot(index, int(action_space.n)).float()
    return actions.reshape(len(actions), -1).float()


class SkillPolicy(ActorCriticPolicy):
    """SB3's MlpPolicy over ``[o_t, e_z, d]`` with a skill selector and a discriminator (see the module).

    :param observation_space: the view ``[o_t | one-hot z | d]`` (:func:`skill_observation_space`)
    :param action_space: the seat's action space, Discrete or Box
    :param lr_schedule: SB3's learning-rate schedule
    :param skills: M, at least 1 (the settings ask for 2; 1 is plain PPO with extra inputs, for tests)
    :param period: k, env steps a chosen skill runs before the selector chooses again
    :param random_skill: the ablation: a uniform draw in place of the selector
    :param kwargs: the rest of SB3's ``ActorCriticPolicy`` arguments (``net_arch``, ``activation_fn``, ...); its
        features extractor is always :class:`SkillExtractor`
    """

    features_extractor: SkillExtractor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule,
        skills: int = 4,
        period: int = 8,
        random_skill: bool = False,
        **kwargs: Any,
    ):
        self.skills, self.period, self.random_skill = int(skills), int(period), bool(random_skill)
        kwargs |= {"features_extractor_class": SkillExtractor, "features_extractor_kwargs": {"skills": self.skills}}
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        params = super()._get_constructor_parameters()
        params.pop("features_extractor_class", None), params.pop("features_extractor_kwargs", None)
        return params | {"skills": self.skills, "period": self.period, "random_skill": self.random_skill}

    def _build_mlp_extractor(self) -> None:
        obs_dim = self.features_extractor.obs_dim
        self.mlp_extractor = SkillMlpExtractor(
            self.features_dim, obs_dim, net_arch=self.net_arch, activation_fn=self.activation_fn, device=self.device
        )

    def _build(self, lr_schedule) -> None:
        obs_dim = self.features_extractor.obs_dim
        width = int(self.action_space.n) if isinstance(self.action_space, spaces.Discrete) else self.action_dim
        self.selector = _mlp(obs_dim, [SELECTOR_HIDDEN], SKILL_DIM)
        self.discriminator = _mlp(obs_dim + width, [DISCRIMINATOR_HIDDEN] * 2, self.skills)
        super()._build(lr_schedule)  # the MLPs, the heads, and the optimizer over every parameter

    @property
    def action_dim(self) -> int:
        """Numbers in one Box action (1 for a Discrete one)."""
        return int(np.prod(self.action_space.shape or (1,)))

    # --- the selector -------------------------------------------------------------------------
    def selector_logits(self, obs: torch.Tensor) -> torch.Tensor:
        """``MLP(o) E^T``: the selector's logits over the M skills, (B, M).

        :param obs: (B, D) observations ``o_t`` (not views)
        """
        return self.selector(obs) @ self.features_extractor.embedding.T

    def select(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """Skills for B streams at a decision step, a (B,) long tensor.

        :param obs: (B, D) observations ``o_t``
        :param deterministic: the selector's argmax (``random_skill``: a draw seeded by each observation) instead of
            a sample (drawn from torch's global generator, as SB3 samples actions)
        """
        if self.random_skill:
            if deterministic:
                rows = obs.detach().cpu().numpy().astype(np.float32)
                return torch.as_tensor([zlib.crc32(row.tobytes()) % self.skills for row in rows], device=obs.device)
            return torch.randint(self.skills, (len(obs),), device=obs.device)
        logits = self.selector_logits(obs)
        if deterministic:
            return logits.argmax(dim=1)
        return torch.multinomial(torch.softmax(logits, dim=1), 1).reshape(-1)

    def selection_log_prob(self, view: torch.Tensor) -> torch.Tensor:
        """``d log pi_sel(z|o)`` per row: the selector's part of the joint log-probability (0 off decision steps
        and under ``random_skill``, whose uniform draw has no parameters).

        :param view: (B, D + M + 1) policy observations
        """
        obs, skill, deciding = self.features_extractor.split(view)
        if self.random_skill:
            return torch.zeros_like(deciding)
        log_p = torch.log_softmax(self.selector_logits(obs), dim=1).gather(1, skill[:, None])[:, 0]
        return deciding * log_p

    def forward(self, obs: torch.Tensor, deterministic: bool = False):
        """SB3's ``forward`` (actions, values, log-probs) with the joint log-probability at decision steps.

        :param obs: (B, D + M + 1) policy observations
        :param deterministic: the actor's greedy action instead of a sample
        """
        actions, values, log_prob = super().forward(obs, deterministic)
        return actions, values, log_prob + self.selection_log_prob(obs)

    def evaluate_actions(self, obs, actions: torch.Tensor):
        """SB3's ``evaluate_actions`` (values, log-probs, entropy) with the joint log-probability at decision steps;
        the entropy is the actor's.

        :param obs: (B, D + M + 1) policy observations
        :param actions: the actions taken
        """
        values, log_prob, entropy = super().evaluate_actions(obs, actions)
        return values, log_prob + self.selection_log_prob(obs), entropy

    # --- the discriminator and the intrinsic reward --------------------------------------------
    def discriminator_logits(self, view: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``q(. | o, a)``'s logits over the M skills, (B, M).

        :param view: (B, D + M + 1) policy observations, or (B, D) observations ``o_t`` (only the first D
            columns are read)
        :param actions: the B actions taken, as the rollout buffer holds them
        """
        obs = view[:, : self.features_extractor.obs_dim]
        return self.discriminator(torch.cat([obs, encode_actions(actions, self.action_space)], dim=1))

    def intrinsic_rewards(self, view: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(``r_m``, ``r_s``) per row: eq. 7's per-sample lower bound and the selector's entropy reward.

        :param view: (B, D + M + 1) policy observations of the step
        :param actions: the B actions taken from them (unclipped, as the buffer holds them)
        :return: ``r_m = log q(z|o,a) - log pi(a|o,z) + log M`` and ``r_s = -d log pi_sel(z|o)`` (under
            ``random_skill``, ``d log M``)
        """
        obs, skill, deciding = self.features_extractor.split(view)
        log_q = torch.log_softmax(self.discriminator_logits(view, actions), dim=1).gather(1, skill[:, None])[:, 0]
        taken = actions.reshape(len(actions), -1)[:, 0] if isinstance(self.action_space, spaces.Discrete) else actions
        log_pi = self.get_distribution(view).log_prob(taken)
        r_m = log_q - log_pi + math.log(self.skills)
        if self.random_skill:
            return r_m, deciding * math.log(self.skills)
        return r_m, -self.selection_log_prob(view)


# --- who keeps each stream's skill ----------------------------------------------------------------------
class SkillTrack:
    """Each stream's skill in force and the env steps it still runs (0: the selector chooses on the next step).

    A stream is any hashable key: a game copy of a learner, a cell ``(stream, seat)`` of the acting engine.

    :param period: k, the steps a chosen skill runs
    """

    def __init__(self, period: int):
        self.period = period
        self.skill: dict[Hashable, int] = {}
        self.left: dict[Hashable, int] = {}

    def start(self, streams: Iterable[Hashable]) -> None:
        """New episodes in ``streams``: the selector chooses on their next step.

        :param streams: stream keys; keys never seen before are fine
        """
        for s in streams:
            self.skill.pop(s, None), self.left.pop(s, None)

    def due(self, streams: Iterable[Hashable]) -> np.ndarray:
        """Per stream, whether the selector chooses on its next step, (B,) bool.

        :param streams: stream keys
        """
        return np.array([self.left.get(s, 0) <= 0 for s in streams], dtype=bool)

    def choose(self, policy: SkillPolicy, obs: np.ndarray, streams: list, deterministic: bool) -> np.ndarray:
        """Let the selector choose for the streams whose choice is due, then ``[o_t | one-hot z | d]`` of all,
        and count the step: the skills in force run one step less.

        :param policy: the skill policy that acts
        :param obs: the streams' observations ``o_t``, (B, ...) in ``streams``' order
        :param streams: B stream keys
        :param deterministic: greedy selection (:meth:`SkillPolicy.select`)
        :return: the views, (B, D + M + 1) float32
        """
        due = self.due(streams)
        if due.any():
            flat = np.asarray(obs, dtype=np.float32).reshape(len(streams), -1)[due]
            with torch.no_grad():
                chosen = policy.select(torch.as_tensor(flat, device=policy.device), deterministic).cpu().numpy()
            for s, z in zip([s for s, d in zip(streams, due) if d], chosen.tolist()):
                self.skill[s], self.left[s] = int(z), self.period
        view = self.view(obs, streams, due, policy.skills)
        for s in streams:
            self.left[s] -= 1
        return view

    def view(self, obs: np.ndarray, streams: list, deciding: np.ndarray, n_skills: int) -> np.ndarray:
        """``[o_t | one-hot z | d]`` of ``streams`` with their skills in force (0 where none is yet).

        :param obs: the streams' observations, (B, ...)
        :param streams: B stream keys
        :param deciding: B flags ``d``
        :param n_skills: M
        """
        return skill_view(obs, np.array([self.skill.get(s, 0) for s in streams]), deciding, n_skills)


class SkillActor:
    """A skill policy acting (not learning) in many episodes at once: one skill in force per stream.

    :param policy: the skill policy that acts; it is not copied, so its updates reach the actor
    """

    def __init__(self, policy: SkillPolicy):
        self.policy = policy
        self.track = SkillTrack(policy.period)

    def start(self, streams: Iterable[Hashable]) -> None:
        """New episodes in ``streams``: the selector chooses on their next step.

        :param streams: stream keys (hashable)
        """
        self.track.start(streams)

    def predict(self, observation: np.ndarray, deterministic: bool = False, streams=None) -> tuple[np.ndarray, None]:
        """Actions for a batch (B, ...) of ``streams``, choosing skills where due.

        :param observation: a batch of the seat's own observations ``o_t``, one per stream
        :param deterministic: greedy selection and greedy actions instead of samples
        :param streams: B stream keys, in the batch's order; None means 0..B-1
        :return: (the actions, shape (B, ...), None), as SB3's ``predict`` without a state
        """
        streams = list(range(len(observation))) if streams is None else list(streams)
        view = self.track.choose(self.policy, observation, streams, deterministic)
        actions, _ = self.policy.predict(view, deterministic=deterministic)
        return actions, None

    def skills_of(self, streams: Iterable[Hashable]) -> list[int]:
        """The skills in force in ``streams`` (after their last step; -1 where none was chosen).

        :param streams: stream keys
        """
        return [self.track.skill.get(s, -1) for s in streams]


# --- the update ---------------------------------------------------------------------------------------
class _SkillLoss(PPOKLPenalty):
    """Adds the discriminator's cross-entropy to every minibatch's loss of
    :class:`~selfplay.ppo_klpen.PPOKLPenalty`'s train, its gradients clipped apart from PPO's.

    :param skill_beta_m: beta_m, the weight of ``r_m`` in the reward (read by the learner)
    :param skill_beta_s: beta_s, the weight of ``r_s``
    """

    def __init__(self, *args, skill_beta_m: float = 0.05, skill_beta_s: float = 0.01, **kwargs):
        self.skill_beta_m, self.skill_beta_s = skill_beta_m, skill_beta_s
        super().__init__(*args, **kwargs)

    def _loss(self, batch, clip_range: float):
        loss, parts, kl = super()._loss(batch, clip_range)
        policy = self.policy
        assert isinstance(policy, SkillPolicy)
        logits = policy.discriminator_logits(batch.observations, batch.actions)
        skill = policy.features_extractor.split(batch.observations)[1]
        cross_entropy = torch.nn.functional.cross_entropy(logits, skill)
        accuracy = (logits.argmax(dim=1) == skill).float().mean()
        parts = parts | {"skill_discriminator_loss": cross_entropy.detach(), "skill_discriminator_accuracy": accuracy}
        return loss + cross_entropy, parts, kl

    def _clip_gradients(self) -> None:
        policy = self.policy
        assert isinstance(policy, SkillPolicy)
        own = {id(p) for p in policy.discriminator.parameters()}
        torch.nn.utils.clip_grad_norm_([p for p in policy.parameters() if id(p) not in own], self.max_grad_norm)
        torch.nn.utils.clip_grad_norm_(policy.discriminator.parameters(), self.max_grad_norm)


class SkillPPOKLPenalty(_SkillLoss):
    """Seed 002's adaptive-KL PPO with HSL's discriminator."""


class SkillPPO(_SkillLoss):
    """SB3's clipped PPO loss with HSL's discriminator: the penalised train with the ratio clipped and the penalty
    held at 0 (SB3's own ``PPO.train`` has no place for another loss term).

    :param args: SB3 ``PPO``'s positional arguments (policy, env, ...).
    :param kwargs: its keyword arguments, and ``skill_beta_m`` and ``skill_beta_s``; ``kl_beta`` and ``kl_clip``
        are fixed (0, True).
    """

    ADAPTS_BETA = False

    def __init__(self, *args, **kwargs):
        super().__init__(*args, kl_beta=0.0, kl_clip=True, **kwargs)


SKILL_ALGOS: dict[str, type[PPO]] = {"ppo": SkillPPO, "ppo_klpen": SkillPPOKLPenalty}
"""``PPOConfig.algo`` -> the HSL algorithm built on it."""
