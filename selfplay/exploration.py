"""Exploration for PPO seats (seed 003: "Empirical analysis of exploration strategies in QMIX", Master's thesis,
Universitat Pompeu Fabra, supervisor Vicenç Gómez): an entropy-coefficient schedule with the thesis's three
softmax variants, an epsilon mixture with the uniform policy, a Boltzmann temperature and a UCB1 count bonus, each
set per policy under ``ppo.``.

The thesis explores with QMIX's action values; here the same ideas act on PPO's policy, adapted so that the
update stays on-policy:

- **Entropy schedule**: ``ent_coef`` (beta) moves linearly to ``ent_coef_end`` over ``exploration_steps``.
  Variant 1 (``entropy_softmax = "plain"``) is PPO's own ``-beta H(pi)``. Variants 2 and 3 regularise the
  entropy of a tempered softmax of the policy's logits, ``softmax(logits / beta)`` and
  ``softmax(logits * beta / sigma)`` with sigma decaying from 1000 to 1 (the thesis's equation 4.1), where the
  thesis tempers the softmax it maps its Q-values through; the policy still acts from its own softmax. PPO's
  logged ``train/entropy_loss`` is then that tempered entropy.
- **Epsilon mixture**: the policy acts from ``(1 - eps) pi + eps uniform`` (the thesis's epsilon-greedy mixes
  the uniform with the greedy action; PPO's policy is already stochastic, so it mixes with pi), uniform over the
  Box for continuous seats. The mixture's log-probability is what the rollout stores and the update optimises.
- **Boltzmann**: the policy acts from ``softmax(logits / temperature)``, the thesis's ``rho``.
- **UCB1**: ``c sqrt(2 ln t / N_t(a))`` is added to each logit (the thesis adds it to Q and takes the argmax);
  the sum is sampled, so PPO keeps a log-probability. ``N_t(a)`` is floored at 1 (an action never taken gets the
  bonus of one taken once).

Every value is set at a rollout's start and held through that rollout and its update: the update's ratios then
compare the distribution its actions were drawn from (a schedule moves in steps of one rollout; the thesis's
50k steps are 24 rollouts of the default 2048). Greedy acting (``deterministic=True``: tournaments, reports,
play) takes the policy's own argmax or mean, whatever the exploration.

Written by hand: SB3 takes no schedule for ``ent_coef`` (SB3 issues #316 and #2111) and has no exploring
distributions for PPO.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.distributions import CategoricalDistribution, DiagGaussianDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticCnnPolicy, ActorCriticPolicy
from torch.distributions import Categorical

from selfplay.config import PPOConfig

SIGMA_START, SIGMA_END = 1000.0, 1.0  # seed 003's variant 3: sigma decays linearly from 1000 to 1


def linear(start: float, end: float, steps: int, samples: int) -> float:
    """A schedule's value after ``samples`` env steps: ``start`` to ``end`` linearly over ``steps``, then ``end``.

    :param start: the value at 0
    :param end: the value from ``steps`` on
    :param steps: the schedule's span; 0 keeps ``start`` throughout
    :param samples: env steps so far (the policy's own, summed over the copies)
    """
    if steps <= 0:
        return start
    return end if samples >= steps else start + (end - start) * samples / steps


@dataclass(frozen=True)
class Exploration:
    """How a policy acts and regularises during one rollout and its update.

    :param epsilon: weight of the uniform policy in the mixture it acts from
    :param temperature: the logits are divided by it (discrete seats)
    :param bonus: per action, added to the logits after the temperature (UCB1); empty: none
    :param entropy_scale: the entropy regularised is that of ``softmax(logits * entropy_scale)``; None: of the
        distribution the policy acts from
    """

    epsilon: float = 0.0
    temperature: float = 1.0
    bonus: tuple[float, ...] = ()
    entropy_scale: float | None = None

    @property
    def neutral(self) -> bool:
        """Whether this is plain PPO's distribution and entropy."""
        return self == Exploration()


NEUTRAL = Exploration()


class ExploringCategorical(CategoricalDistribution):
    """A categorical policy explored as :class:`Exploration` says; its mode is the policy's own argmax.

    :param action_dim: the number of actions
    :param exploration: the temperature, bonus, epsilon and entropy scale to apply
    """

    def __init__(self, action_dim: int, exploration: Exploration):
        super().__init__(action_dim)
        self.exploration = exploration
        self.greedy = torch.empty(0)

    def proba_distribution(self, action_logits: torch.Tensor) -> ExploringCategorical:
        """Set the distribution from the policy's logits (as SB3's ``CategoricalDistribution``).

        :param action_logits: the policy network's logits, (B, actions)
        """
        e = self.exploration
        self.greedy = action_logits
        logits = action_logits / e.temperature
        if e.bonus:
            logits = logits + torch.as_tensor(e.bonus, dtype=logits.dtype, device=logits.device)
        if e.epsilon > 0:
            probs = (1 - e.epsilon) * torch.softmax(logits, dim=-1) + e.epsilon / self.action_dim
            self.distribution = Categorical(probs=probs)
        else:
            self.distribution = Categorical(logits=logits)
        return self

    def mode(self) -> torch.Tensor:
        """The policy's own greedy action (exploration never changes it)."""
        return torch.argmax(self.greedy, dim=1)

    def entropy(self) -> torch.Tensor:
        """The regularised entropy: of the acted distribution, or of the tempered softmax (variants 2 and 3)."""
        scale = self.exploration.entropy_scale
        if scale is None:
            return self.distribution.entropy()
        return Categorical(logits=self.greedy * scale).entropy()


class EpsilonGaussian(DiagGaussianDistribution):
    """A diagonal Gaussian policy mixed with the uniform distribution over its action Box, weight ``epsilon``.

    :param action_dim: the action dimensions
    :param low: the Box's lower bounds, a tensor of (action_dim,)
    :param high: its upper bounds
    :param epsilon: the uniform's weight, in (0, 1]
    """

    def __init__(self, action_dim: int, low: torch.Tensor, high: torch.Tensor, epsilon: float):
        super().__init__(action_dim)
        self.low, self.high, self.epsilon = low, high, epsilon
        self.log_volume = float(torch.log(high - low).sum())

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        """``log((1 - eps) N(a) + eps U(a))``, U's density 0 outside the Box.

        :param actions: (B, action_dim) actions, as sampled (unclipped)
        """
        gaussian = super().log_prob(actions)
        inside = ((actions >= self.low) & (actions <= self.high)).all(dim=-1)
        uniform = torch.where(inside, -self.log_volume, -math.inf).to(gaussian.dtype)
        if self.epsilon >= 1:
            return uniform
        return torch.logaddexp(math.log1p(-self.epsilon) + gaussian, math.log(self.epsilon) + uniform)

    def entropy(self) -> None:
        """None: a mixture's entropy has no closed form (SB3's PPO then uses ``-log_prob`` of the actions)."""
        return None

    def sample(self) -> torch.Tensor:
        """A Gaussian draw, replaced by a uniform one in the Box with probability ``epsilon`` per row."""
        gaussian = super().sample()
        uniform = self.low + (self.high - self.low) * torch.rand_like(gaussian)
        pick = torch.rand(gaussian.shape[:-1], device=gaussian.device) < self.epsilon
        return torch.where(pick.unsqueeze(-1), uniform, gaussian)


class ExploringPolicy(ActorCriticPolicy):
    """SB3's ``MlpPolicy`` whose action distribution follows :attr:`exploration` (set by its learner at each
    rollout's start; a loaded or copied policy starts at :data:`NEUTRAL`, plain PPO's). Its parameters are the
    MlpPolicy's, so its checkpoints load as one too."""

    exploration: Exploration = NEUTRAL

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Distribution:
        e = self.exploration
        if e.neutral:
            return super()._get_action_dist_from_latent(latent_pi)
        mean_actions = self.action_net(latent_pi)
        if isinstance(self.action_space, spaces.Discrete):
            return ExploringCategorical(int(self.action_space.n), e).proba_distribution(mean_actions)
        assert isinstance(self.action_space, spaces.Box) and e.epsilon > 0, "checked by PPOConfig.check_actions"
        low = torch.as_tensor(self.action_space.low, device=mean_actions.device)
        high = torch.as_tensor(self.action_space.high, device=mean_actions.device)
        dist = EpsilonGaussian(int(np.prod(self.action_space.shape)), low, high, e.epsilon)
        return dist.proba_distribution(mean_actions, self.log_std)


class ExploringCnnPolicy(ExploringPolicy, ActorCriticCnnPolicy):
    """SB3's ``CnnPolicy`` explored as :class:`ExploringPolicy`."""


EXPLORING_POLICIES = {"MlpPolicy": ExploringPolicy, "CnnPolicy": ExploringCnnPolicy}
"""``PPOConfig.policy`` -> the exploring class its model gets where ``PPOConfig.explores``."""


class Explorer:
    """One learner's exploration over its training: the schedules' values at each rollout's start (set on its
    model, and held through the rollout and its update) and UCB1's counts of the actions it took.

    :param ppo: the policy's settings (``ent_coef``, ``epsilon``, ``temperature`` and their ``_end``,
        ``exploration_steps``, ``ucb_c``, ``entropy_softmax``)
    :param action_space: the seat's action space (its size for the counts)
    """

    def __init__(self, ppo: PPOConfig, action_space: spaces.Space):
        self.ppo = ppo
        n = int(action_space.n) if isinstance(action_space, spaces.Discrete) else 0
        self.counts = np.zeros(n if ppo.ucb_c > 0 else 0, dtype=np.int64)
        """How often the policy took each action so far (UCB1 only)."""
        self.start = 0
        """The policy's env steps at the rollout's start, which set the schedules' values."""
        self.start_counts = self.counts.copy()
        """The counts at the rollout's start, which set its bonus."""

    def values(self) -> tuple[float, Exploration]:
        """(the entropy coefficient, the exploration) of the rollout in progress."""
        p, t = self.ppo, self.start
        ent_coef = linear(p.ent_coef, p.ent_coef_end, p.exploration_steps, t)
        scale = None
        if p.entropy_softmax == "beta":
            scale = 1 / ent_coef
        elif p.entropy_softmax == "annealed":
            scale = ent_coef / linear(SIGMA_START, SIGMA_END, p.exploration_steps, t)
        bonus: tuple[float, ...] = ()
        if len(self.counts):
            taken = max(int(self.start_counts.sum()), 1)
            floored = np.maximum(self.start_counts, 1)
            bonus = tuple((p.ucb_c * np.sqrt(2 * math.log(taken) / floored)).tolist())
        exploration = Exploration(
            epsilon=linear(p.epsilon, p.epsilon_end, p.exploration_steps, t),
            temperature=linear(p.temperature, p.temperature_end, p.exploration_steps, t),
            bonus=bonus,
            entropy_scale=scale,
        )
        return ent_coef, exploration

    def start_rollout(self, model) -> None:
        """A rollout starts: the schedules' values at the model's env steps now go on the model.

        :param model: the learner's SB3 model (its ``num_timesteps`` sets the values; its ``ent_coef`` and, for an
            :class:`ExploringPolicy`, its policy's ``exploration`` are set)
        """
        self.start = int(model.num_timesteps)
        self.start_counts = self.counts.copy()
        self.apply(model)

    def apply(self, model) -> None:
        """Put the rollout's values on ``model`` (its ``ent_coef``, its policy's ``exploration``).

        :param model: the learner's SB3 model
        """
        model.ent_coef, exploration = self.values()
        if isinstance(model.policy, ExploringPolicy):
            model.policy.exploration = exploration

    def observe(self, actions: np.ndarray) -> None:
        """Count the actions the policy took (UCB1).

        :param actions: the actions of one step in every copy, (K,) integers
        """
        if len(self.counts):
            self.counts += np.bincount(np.asarray(actions, dtype=np.int64).ravel(), minlength=len(self.counts))

    def log(self, logger) -> None:
        """Record the rollout's values in the model's logger (``explore/...``, each update).

        :param logger: the model's SB3 ``Logger``
        """
        ent_coef, e = self.values()
        logger.record("explore/ent_coef", ent_coef)
        logger.record("explore/epsilon", e.epsilon)
        logger.record("explore/temperature", e.temperature)
        if e.bonus:
            logger.record("explore/ucb_bonus_max", max(e.bonus))
        if e.entropy_scale is not None:
            logger.record("explore/entropy_scale", e.entropy_scale)

    def state(self) -> dict[str, Any]:
        """The rollout's start and the counts, as a checkpoint's ``state.json`` stores them (plain JSON)."""
        return {"start": self.start, "counts": self.counts.tolist(), "start_counts": self.start_counts.tolist()}

    def restore(self, state: dict[str, Any], model) -> None:
        """Continue from :meth:`state` (a resumed rollout), its values back on ``model``.

        :param state: as :meth:`state` gave it
        :param model: the learner's SB3 model
        """
        self.start = int(state["start"])
        self.counts = np.asarray(state["counts"], dtype=np.int64)
        self.start_counts = np.asarray(state["start_counts"], dtype=np.int64)
        self.apply(model)
