"""PPO with an adaptive KL penalty (seed 002, section 4.1, Algorithm 1; Schulman et al. 2017, section 4).

The surrogate is ``E[ratio * A] - beta * KL(pi_old || pi)``, optionally also
clipped. After each update ``beta`` adapts to the measured KL: by Algorithm 1's
rule (halved below ``kl_target / 1.5``, doubled above ``kl_target * 1.5``), or,
with a ``kl_tolerance``, by TF-Agents' rule that seed 002's runs used (divided
by 1.5 below ``kl_target * (1 - tolerance)``, multiplied by 1.5 above
``kl_target * (1 + tolerance)``). Everything else (rollouts, buffers, saving
and loading) is SB3's PPO or sb3-contrib's RecurrentPPO: only ``train()``
differs, because their losses have no penalty term to switch on.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from stable_baselines3 import PPO

from selfplay import sb3_internals

if TYPE_CHECKING:
    _Algorithm = PPO  # the attributes train() reads; RecurrentPPO has the same ones
else:
    _Algorithm = object

KL_TARGET = 0.01  # d_targ
INITIAL_BETA = 1.0
BETA_BOUNDS = (1e-4, 1e4)  # keep beta finite when the measured KL sits far from the target for long


def update_beta(beta: float, kl: float, kl_target: float, tolerance: float = 0.0) -> float:
    """The next penalty weight: Algorithm 1's rule, or TF-Agents' with a ``tolerance`` > 0 (see the module).

    :param beta: the penalty weight of the update just done
    :param kl: the KL(pi_old || pi) measured over that update's last epoch
    :param kl_target: the KL the penalty steers towards (d_targ)
    :param tolerance: 0 for Algorithm 1's rule (halve below ``kl_target / 1.5``, double above ``kl_target * 1.5``);
        above 0, the relative band of TF-Agents' rule (divide or multiply by 1.5 outside
        ``kl_target * (1 +- tolerance)``)
    :return: the new weight, kept within :data:`BETA_BOUNDS`
    """
    if tolerance > 0:
        low, high, factor = kl_target * (1 - tolerance), kl_target * (1 + tolerance), 1.5
    else:
        low, high, factor = kl_target / 1.5, kl_target * 1.5, 2.0
    if kl < low:
        beta /= factor
    elif kl > high:
        beta *= factor
    return float(np.clip(beta, *BETA_BOUNDS))


class _KLPenaltyTrain(_Algorithm):
    """``train()`` on the KL-penalised surrogate, for SB3's PPO and sb3-contrib's RecurrentPPO alike.

    The two differ only in how a minibatch is evaluated: RecurrentPPO's come in padded sequences, so every
    mean is over the mask of real steps (its own ``train()`` does the same).

    :param kl_target: the KL the penalty steers towards (d_targ).
    :param kl_beta: the penalty's initial weight.
    :param kl_clip: also clip the ratio as standard PPO does ("besides clipping").
    :param kl_tolerance: 0 for Algorithm 1's rule, else TF-Agents' rule with this tolerance.
    """

    TRAIN_STATE = ("kl_beta",)
    """What ``train()`` changes besides the weights (:mod:`selfplay.updates` carries it between processes)."""
    ADAPTS_BETA = True
    """False: the penalty stays at ``kl_beta`` (0 with ``kl_clip``: SB3's clipped PPO loss)."""

    def __init__(
        self,
        *args,
        kl_target: float = KL_TARGET,
        kl_beta: float = INITIAL_BETA,
        kl_clip: bool = False,
        kl_tolerance: float = 0.0,
        **kwargs,
    ):
        self.kl_target, self.kl_beta, self.kl_clip, self.kl_tolerance = kl_target, kl_beta, kl_clip, kl_tolerance
        super().__init__(*args, **kwargs)

    def _evaluate(self, batch, actions) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """(values, log_prob, entropy, mask of real steps or None) of a minibatch."""
        values, log_prob, entropy = self.policy.evaluate_actions(batch.observations, actions)
        return values.flatten(), log_prob, entropy, None

    def _loss(self, batch, clip_range: float) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
        """(loss, its logged parts, the KL estimate) of one minibatch."""
        discrete = isinstance(self.action_space, spaces.Discrete)
        actions = batch.actions.long().flatten() if discrete else batch.actions
        values, log_prob, entropy, mask = self._evaluate(batch, actions)
        advantages = batch.advantages
        if self.normalize_advantage and len(advantages) > 1:
            std = advantages.std() if mask is None else advantages[mask].std()
            advantages = (advantages - _mean(advantages, mask)) / (std + 1e-8)
        log_ratio = log_prob - batch.old_log_prob
        ratio = torch.exp(log_ratio)
        surrogate = advantages * ratio
        if self.kl_clip:
            surrogate = torch.min(surrogate, advantages * torch.clamp(ratio, 1 - clip_range, 1 + clip_range))
        kl = _mean((ratio - 1) - log_ratio, mask)  # unbiased, non-negative estimate of KL(pi_old || pi)
        policy_loss = -_mean(surrogate, mask) + self.kl_beta * kl
        value_loss = _mean((batch.returns - values) ** 2, mask)
        entropy_loss = -_mean(-log_prob if entropy is None else entropy, mask)
        loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
        parts = {"policy_gradient_loss": policy_loss, "value_loss": value_loss, "entropy_loss": entropy_loss}
        return loss, parts, kl

    def _clip_gradients(self) -> None:
        """Clip the minibatch's gradients to ``max_grad_norm``, over all the policy's parameters as SB3 does."""
        torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)

    def train(self) -> None:
        """One PPO update over the rollout: ``n_epochs`` passes of minibatches of the penalised surrogate, then the
        penalty's weight adapts to the last epoch's KL (seed 002)."""
        self.policy.set_training_mode(True)
        sb3_internals.update_learning_rate(self, self.policy.optimizer)
        # SB3 types clip_range as a float; _setup_model made it a schedule (SB3's PPO.train ignores this too)
        clip_range = self.clip_range(sb3_internals.progress_remaining(self))  # type: ignore[operator]
        logs: dict[str, list[float]] = {}
        kls: list[float] = []
        for _ in range(self.n_epochs):
            kls = []  # the KL after the last epoch is the one the rule measures
            for batch in self.rollout_buffer.get(self.batch_size):
                loss, parts, kl = self._loss(batch, clip_range)
                self.policy.optimizer.zero_grad()
                loss.backward()
                self._clip_gradients()
                self.policy.optimizer.step()
                for key, value in parts.items():
                    logs.setdefault(key, []).append(value.item())
                kls.append(kl.item())
        n_updates = sb3_internals.add_updates(self, self.n_epochs)
        measured = float(np.mean(kls))
        self.logger.record("train/kl_beta", self.kl_beta)
        if self.ADAPTS_BETA:
            self.kl_beta = update_beta(self.kl_beta, measured, self.kl_target, self.kl_tolerance)
        for key, values in logs.items():
            self.logger.record(f"train/{key}", np.mean(values))
        self.logger.record("train/approx_kl", measured)
        self.logger.record("train/kl_target", self.kl_target)
        self.logger.record("train/n_updates", n_updates, exclude="tensorboard")
        self.logger.record("train/learning_rate", self.policy.optimizer.param_groups[0]["lr"])


def _mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """The mean over the real steps (``mask``) of a minibatch, or over all of it."""
    return x.mean() if mask is None else x[mask].mean()


class PPOKLPenalty(_KLPenaltyTrain, PPO):
    """SB3's PPO with ``train()`` optimising the KL-penalised surrogate."""


class RecurrentPPOKLPenalty(_KLPenaltyTrain, RecurrentPPO):  # type: ignore[misc]  # PPO is only the typing base
    """sb3-contrib's RecurrentPPO with ``train()`` optimising the KL-penalised surrogate (seed 002's CNN-LSTM)."""

    def _evaluate(self, batch, actions):
        values, log_prob, entropy = self.policy.evaluate_actions(  # type: ignore[call-arg]  # a recurrent policy
            batch.observations, actions, batch.lstm_states, batch.episode_starts
        )
        return values.flatten(), log_prob, entropy, batch.mask > 1e-8
