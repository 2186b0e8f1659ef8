"""LOSI (seed 000): a trajectory encoder whose embedding of the opponent's strategy conditions a PPO policy.

Seed 000 builds LOSI on QMIX; here it is an SB3 policy and a PPO loss term:

- **What the encoder reads.** A GRU runs over the seat's last ``context_window``
  transitions ``[o_t, a_{t-1}, r_{t-1}]`` (zeros before the episode's first
  step): :class:`~selfplay.observations.TransitionHistory` keeps them per game
  stream in training and in tournaments, and the policy observes
  ``[o_t | the window]`` flat. The window is the encoder's recurrent state:
  because every sample carries its own, PPO's shuffled minibatches train it
  exactly, which an LSTM state carried across steps (sb3-contrib's
  RecurrentPPO) needs whole sequences for.
  ``context_encoder = "mlp"`` swaps the GRU for two tanh layers over the
  flattened window (the same sizes): with ``losi_lambda_max = 0`` as well,
  the control that has the history but neither the recurrence nor the loss.
- **What it conditions.** The GRU's last state becomes ``z`` (``Z_DIM``), and
  the features both the actor and the critic read are ``[o_t, z]``
  (:class:`LosiExtractor`, SB3's shared features extractor).
- **How it learns.** Jointly with PPO, ``L = L_PPO + lambda(t) L_NCE``: the
  prototype InfoNCE of eq. 5 (cosine similarity of ``z`` to ``K`` prototypes,
  temperature ``NCE_TEMPERATURE``, the nearest prototype the positive), the
  prototypes moved by an EMA (eq. 6, momentum ``NCE_MOMENTUM``), and
  ``lambda(t) = lambda_max (1 - exp(-beta t))`` over PPO updates ``t`` (eq. 10).

Checkpoints stay SB3 zips: the prototypes are a buffer of the policy's
``state_dict``, and :func:`selfplay.checkpoints.load_policy` rebuilds the
network from run.json. Hand-written because no maintained library offers a
contrastive auxiliary loss inside SB3's PPO.
"""

from __future__ import annotations

import math

import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from selfplay import sb3_internals
from selfplay.config import CONTEXT_ENCODERS
from selfplay.ppo_klpen import PPOKLPenalty

CONTEXT_HIDDEN = 64  # GRU units (seed 000's ctx_hid)
Z_DIM = 16  # embedding size (seed 000's z_dim)
NCE_TEMPERATURE = 0.07  # tau of eq. 5 (seed 000's nce_temperature)
NCE_MOMENTUM = 0.9  # alpha of eq. 6 (seed 000's nce_momentum)


class LosiExtractor(BaseFeaturesExtractor):
    """``[o_t | window]`` -> ``[o_t, z]``: the GRU encoder over the window, its embedding beside the observation.

    The prototypes live here too (a buffer: saved with the weights, not trained by gradients), and
    :attr:`last_z` keeps the embedding of the last forward pass for the loss.

    :param observation_space: the policy's flat ``[o_t | window]`` space, ``(obs_dim + window * step,)``
        (:func:`~selfplay.observations.policy_observation_space`).
    :param obs_dim: length of the flattened observation ``o_t``; the features are ``obs_dim + Z_DIM`` long.
    :param window: transitions in the window (``PPOConfig.context_window``); what follows ``o_t`` must split into
        this many equal steps, else ValueError.
    :param prototypes: K, the prototypes of the InfoNCE loss (``PPOConfig.losi_prototypes``), drawn at random on
        the unit sphere.
    :param encoder: what reads the window (``PPOConfig.context_encoder``): ``gru``, or ``mlp`` (two tanh layers over
        the flattened window); anything else is a ValueError.
    """

    prototypes: torch.Tensor

    def __init__(self, observation_space: spaces.Box, obs_dim: int, window: int, prototypes: int, encoder: str = "gru"):
        super().__init__(observation_space, obs_dim + Z_DIM)
        self.obs_dim, self.window, self.encoder = obs_dim, window, encoder
        step = (int(observation_space.shape[0]) - obs_dim) // window
        if obs_dim + window * step != observation_space.shape[0]:
            raise ValueError(f"an observation of {observation_space.shape[0]} is not {obs_dim} + {window} steps")
        if encoder == "gru":
            self.gru = torch.nn.GRU(step, CONTEXT_HIDDEN, batch_first=True)
        elif encoder == "mlp":  # the control: the same window and sizes, no recurrence
            self.mlp = torch.nn.Sequential(
                torch.nn.Linear(window * step, CONTEXT_HIDDEN),
                torch.nn.Tanh(),
                torch.nn.Linear(CONTEXT_HIDDEN, CONTEXT_HIDDEN),
                torch.nn.Tanh(),
            )
        else:
            raise ValueError(f"unknown context encoder {encoder!r}; valid: {', '.join(CONTEXT_ENCODERS)}")
        self.head = torch.nn.Linear(CONTEXT_HIDDEN, Z_DIM)
        self.register_buffer("prototypes", torch.nn.functional.normalize(torch.randn(prototypes, Z_DIM), dim=1))
        self.last_z: torch.Tensor | None = None

    def embed(self, observations: torch.Tensor) -> torch.Tensor:
        """``z`` of a batch of flat observations.

        :param observations: (B, obs_dim + window * step) ``[o_t | window]`` rows; only the window is read.
        :return: (B, ``Z_DIM``).
        """
        context = observations[:, self.obs_dim :]
        if self.encoder == "mlp":
            return self.head(self.mlp(context))
        _, hidden = self.gru(context.reshape(len(observations), self.window, -1))
        return self.head(hidden[-1])

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """``[o_t | window]`` -> ``[o_t, z]``, keeping ``z`` for the loss.

        :param observations: (B, obs_dim + window * step) flat policy observations.
        """
        z = self.embed(observations)
        self.last_z = z
        return torch.cat([observations[:, : self.obs_dim], z], dim=1)


def prototype_nce(z: torch.Tensor, prototypes: torch.Tensor, temperature: float = NCE_TEMPERATURE):
    """Eq. 5 over a batch: (mean loss, each row's nearest prototype by squared distance, eq. 4).

    :param z: (B, ``Z_DIM``) embeddings; the loss's gradient flows into them, not into the choice of the nearest.
    :param prototypes: (K, ``Z_DIM``) prototypes (the extractor's buffer).
    :param temperature: tau of eq. 5, dividing the cosine similarities.
    """
    nearest = torch.cdist(z.detach(), prototypes).argmin(dim=1)
    logits = torch.nn.functional.normalize(z, dim=1) @ torch.nn.functional.normalize(prototypes, dim=1).T
    return torch.nn.functional.cross_entropy(logits / temperature, nearest), nearest


@torch.no_grad()
def update_prototypes(prototypes: torch.Tensor, z: torch.Tensor, nearest: torch.Tensor, momentum: float) -> None:
    """Eq. 6 for a batch, in place: each prototype some rows chose moves to ``momentum * p + (1 - momentum) *``
    the mean of those rows' ``z`` (one step per batch, where seed 000's Algorithm 1 loops over episodes).

    :param prototypes: (K, ``Z_DIM``), changed in place.
    :param z: (B, ``Z_DIM``) the batch's embeddings.
    :param nearest: (B,) each row's prototype index, as :func:`prototype_nce` returns it.
    :param momentum: alpha of eq. 6: the share of its old position a chosen prototype keeps.
    """
    for k in nearest.unique():
        prototypes[k] = momentum * prototypes[k] + (1 - momentum) * z[nearest == k].mean(dim=0)


def nce_weight(updates: int, lambda_max: float, beta: float) -> float:
    """Eq. 10: ``lambda(t) = lambda_max (1 - exp(-beta t))`` after ``updates`` PPO updates.

    :param updates: t, the PPO updates so far (one per rollout, whatever its epochs).
    :param lambda_max: the weight's limit (``PPOConfig.losi_lambda_max``); 0 turns the term off.
    :param beta: its rate per update (``PPOConfig.losi_beta``).
    """
    return lambda_max * (1.0 - math.exp(-beta * updates))


class _ContrastiveLoss(PPOKLPenalty):
    """Adds ``lambda(t) L_NCE`` to every minibatch's loss of :class:`~selfplay.ppo_klpen.PPOKLPenalty`'s train.

    :param nce_lambda_max: lambda_max of eq. 10.
    :param nce_beta: beta of eq. 10, per PPO update.
    """

    def __init__(self, *args, nce_lambda_max: float = 0.1, nce_beta: float = 0.2, **kwargs):
        self.nce_lambda_max, self.nce_beta = nce_lambda_max, nce_beta
        super().__init__(*args, **kwargs)

    def _loss(self, batch, clip_range: float):
        loss, parts, kl = super()._loss(batch, clip_range)
        extractor = self.policy.features_extractor
        assert isinstance(extractor, LosiExtractor) and extractor.last_z is not None
        z = extractor.last_z
        nce, nearest = prototype_nce(z, extractor.prototypes)
        weight = nce_weight(sb3_internals.updates(self) // self.n_epochs, self.nce_lambda_max, self.nce_beta)
        update_prototypes(extractor.prototypes, z.detach(), nearest, NCE_MOMENTUM)
        parts = parts | {"nce_loss": nce.detach(), "nce_lambda": torch.tensor(weight)}
        return loss + weight * nce, parts, kl


class LosiPPOKLPenalty(_ContrastiveLoss):
    """Seed 002's adaptive-KL PPO with LOSI's contrastive term."""


class LosiPPO(_ContrastiveLoss):
    """SB3's clipped PPO loss with LOSI's contrastive term: the penalised train with the ratio clipped and the
    penalty held at 0 (SB3's own ``PPO.train`` has no place for another loss term).

    :param args: SB3 ``PPO``'s positional arguments (policy, env, ...).
    :param kwargs: its keyword arguments, and ``nce_lambda_max`` and ``nce_beta``; ``kl_beta`` and ``kl_clip`` are
        fixed (0, True): giving either is a TypeError (``kl_target`` and ``kl_tolerance`` are taken, unused).
    """

    ADAPTS_BETA = False

    def __init__(self, *args, **kwargs):
        super().__init__(*args, kl_beta=0.0, kl_clip=True, **kwargs)


LOSI_ALGOS: dict[str, type[PPO]] = {"ppo": LosiPPO, "ppo_klpen": LosiPPOKLPenalty}
"""``PPOConfig.algo`` -> the LOSI algorithm built on it."""
