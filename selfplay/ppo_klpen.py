"""PPO with an adaptive KL penalty (seed 002, section 4.1, Algorithm 1; Schulman et al. 2017, section 4).

The surrogate is ``E[ratio * A] - beta * KL(pi_old || pi)``, optionally also
clipped; after each update ``beta`` is halved when the measured KL is below
``kl_target / 1.5`` and doubled when above ``kl_target * 1.5``. Everything
else (rollouts, buffers, saving and loading) is SB3's PPO: only ``train()``
differs, because SB3's loss has no penalty term to switch on.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from torch.nn import functional as F

from selfplay import sb3_internals

KL_TARGET = 0.01  # d_targ
INITIAL_BETA = 1.0
BETA_BOUNDS = (1e-4, 1e4)  # keep beta finite when the measured KL sits far from the target for long


def update_beta(beta: float, kl: float, kl_target: float) -> float:
    """Algorithm 1's rule: halve beta when KL < target / 1.5, double it when KL > target * 1.5."""
    if kl < kl_target / 1.5:
        beta /= 2.0
    elif kl > kl_target * 1.5:
        beta *= 2.0
    return float(np.clip(beta, *BETA_BOUNDS))


class PPOKLPenalty(PPO):
    """SB3's PPO with ``train()`` optimising the KL-penalised surrogate.

    :param kl_target: the KL the penalty steers towards (d_targ).
    :param kl_beta: the penalty's initial weight.
    :param kl_clip: also clip the ratio as standard PPO does ("besides clipping").
    """

    TRAIN_STATE = ("kl_beta",)
    """What ``train()`` changes besides the weights (:mod:`selfplay.updates` carries it between processes)."""

    def __init__(
        self, *args, kl_target: float = KL_TARGET, kl_beta: float = INITIAL_BETA, kl_clip: bool = False, **kwargs
    ):
        self.kl_target, self.kl_beta, self.kl_clip = kl_target, kl_beta, kl_clip
        super().__init__(*args, **kwargs)

    def train(self) -> None:
        self.policy.set_training_mode(True)
        sb3_internals.update_learning_rate(self, self.policy.optimizer)
        # SB3 types clip_range as a float; _setup_model made it a schedule (SB3's PPO.train ignores this too)
        clip_range = self.clip_range(sb3_internals.progress_remaining(self))  # type: ignore[operator]
        pg_losses: list[float] = []
        value_losses: list[float] = []
        entropy_losses: list[float] = []
        kls: list[float] = []
        for _ in range(self.n_epochs):
            kls = []  # the KL after the last epoch is the one the rule measures
            for batch in self.rollout_buffer.get(self.batch_size):
                actions = (
                    batch.actions.long().flatten() if isinstance(self.action_space, spaces.Discrete) else batch.actions
                )
                values, log_prob, entropy = self.policy.evaluate_actions(batch.observations, actions)
                advantages = batch.advantages
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                log_ratio = log_prob - batch.old_log_prob
                ratio = torch.exp(log_ratio)
                surrogate = advantages * ratio
                if self.kl_clip:
                    surrogate = torch.min(surrogate, advantages * torch.clamp(ratio, 1 - clip_range, 1 + clip_range))
                kl = torch.mean((ratio - 1) - log_ratio)  # unbiased, non-negative estimate of KL(pi_old || pi)
                policy_loss = -surrogate.mean() + self.kl_beta * kl
                value_loss = F.mse_loss(batch.returns, values.flatten())
                entropy_loss = -torch.mean(-log_prob) if entropy is None else -torch.mean(entropy)
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
                self.policy.optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
                pg_losses.append(policy_loss.item())
                value_losses.append(value_loss.item())
                entropy_losses.append(entropy_loss.item())
                kls.append(kl.item())
        n_updates = sb3_internals.add_updates(self, self.n_epochs)
        measured = float(np.mean(kls))
        self.logger.record("train/kl_beta", self.kl_beta)
        self.kl_beta = update_beta(self.kl_beta, measured, self.kl_target)
        self.logger.record("train/policy_gradient_loss", np.mean(pg_losses))
        self.logger.record("train/value_loss", np.mean(value_losses))
        self.logger.record("train/entropy_loss", np.mean(entropy_losses))
        self.logger.record("train/approx_kl", measured)
        self.logger.record("train/kl_target", self.kl_target)
        self.logger.record("train/n_updates", n_updates, exclude="tensorboard")
        self.logger.record("train/learning_rate", self.policy.optimizer.param_groups[0]["lr"])
