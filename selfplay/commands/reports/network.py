"""What a policy network computes for the analyses: latent features and action distributions.

SB3's ``predict`` returns only actions; the representation analyses (seed 004,
Fig. 9) need the actor's last hidden layer and the counterfactual divergence
(Fig. 5 A-B) needs the full action distribution, so this reads both from the
same forward pass SB3 uses.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

from selfplay import sb3_internals
from selfplay.errors import UsageError
from selfplay.losi import LosiExtractor
from selfplay.skills import SkillPolicy


class PolicyNetwork:
    """A loaded :class:`ActorCriticPolicy` (feed-forward: MLP or CNN) seen through its actor.

    :param policy: the loaded policy, on its device; UsageError unless :meth:`supports` it
    """

    @staticmethod
    def supports(policy) -> bool:
        """Feed-forward SB3 actor-critics of the observation only: an LSTM policy's output also depends on its state,
        a LOSI policy's on its window of past transitions, a skill policy's on its skill in force, which the records'
        observations do not hold.

        :param policy: a loaded policy of any kind (e.g. from :class:`~tournaments.matches.PolicyCache`)
        """
        return (
            isinstance(policy, ActorCriticPolicy)
            and getattr(policy, "lstm_actor", None) is None
            and not isinstance(policy.features_extractor, LosiExtractor)
            and not isinstance(policy, SkillPolicy)
        )

    def __init__(self, policy: ActorCriticPolicy):
        if not self.supports(policy):
            raise UsageError(f"{type(policy).__name__}: latents and action distributions need a feed-forward policy")
        self.policy = policy
        space = policy.action_space
        self.low = space.low if isinstance(space, spaces.Box) else None
        self.high = space.high if isinstance(space, spaces.Box) else None

    @property
    def latent_size(self) -> int:
        """Units of the actor's last hidden layer (the latents a report keeps)."""
        return int(self.policy.mlp_extractor.latent_dim_pi)

    def _latent(self, obs: np.ndarray) -> torch.Tensor:
        obs_t = torch.as_tensor(np.asarray(obs), device=self.policy.device)
        features = self.policy.extract_features(obs_t, self.policy.pi_features_extractor)
        # SB3's return type admits a (pi, vf) pair, which it only gives when no extractor is passed
        return self.policy.mlp_extractor.forward_actor(features)  # type: ignore[arg-type]

    def act(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(actions, latents) for a batch ``obs`` (N, *obs_shape); latents are (N, latent_size) float32.

        :param obs: a batch of observations in the policy's observation space (frame-stacked where it stacks frames);
            SB3's preprocessing (e.g. image scaling) happens here
        :param deterministic: the distribution's mode (greedy, as evaluations play) rather than a sample
        :return: (actions, clipped to a Box action space's bounds; latents)
        """
        with torch.no_grad():
            latent = self._latent(obs)
            dist = sb3_internals.action_distribution_from_latent(self.policy, latent)
            actions = dist.get_actions(deterministic=deterministic).cpu().numpy()
        if self.low is not None:
            actions = np.clip(actions, self.low, self.high)
        return actions, latent.cpu().numpy().astype(np.float32)

    def distribution(self, obs: np.ndarray) -> torch.distributions.Distribution:
        """The torch action distribution for a batch ``obs`` (Categorical or a diagonal Normal).

        :param obs: a batch of observations, (N, *obs_shape)
        """
        with torch.no_grad():
            return sb3_internals.action_distribution_from_latent(self.policy, self._latent(obs)).distribution


def kl_divergence(p: torch.distributions.Distribution, q: torch.distributions.Distribution) -> np.ndarray:
    """KL(p || q) per row, in nats; a diagonal Normal's KL is summed over action dimensions.

    :param p: the reference distributions, a batch of N
    :param q: distributions of the same family and batch shape
    :return: (N,) KL values
    """
    kl = torch.distributions.kl_divergence(p, q)
    if kl.dim() > 1:
        kl = kl.sum(dim=-1)
    return kl.cpu().numpy()
