"""Creating, saving and loading the SB3 models behind each policy of a run.

A policy is SB3's ``MlpPolicy`` or ``CnnPolicy`` trained by PPO (or
PPOKLPenalty), or sb3-contrib's ``MlpLstmPolicy`` / ``CnnLstmPolicy`` trained
by RecurrentPPO (or its KL-penalty variant). Pixel policies are built on the channel-first, frame-stacked
space of :func:`selfplay.observations.policy_observation_space`.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticCnnPolicy, RecurrentActorCriticPolicy
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import ActorCriticCnnPolicy, ActorCriticPolicy, BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import DummyVecEnv

from selfplay import sb3_internals
from selfplay.atomic import write_atomic
from selfplay.config import RECURRENT_POLICIES, PPOConfig
from selfplay.exploration import EXPLORING_POLICIES
from selfplay.losi import LOSI_ALGOS, LosiExtractor
from selfplay.observations import policy_observation_space
from selfplay.ppo_klpen import PPOKLPenalty, RecurrentPPOKLPenalty
from selfplay.skills import SKILL_ALGOS, SkillPolicy, skill_observation_space

ACTIVATIONS = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}
FUSED_ADAM = {"fused": True}
"""SB3's Adam (its policies' default optimizer) as one fused kernel per step: the same update, fewer tensor ops
(test_engine compares it with SB3's default Adam)."""
ALGOS: dict[str, type[PPO] | type[RecurrentPPO]] = {
    "ppo": PPO,
    "ppo_klpen": PPOKLPenalty,
    "recurrent_ppo": RecurrentPPO,
    "recurrent_ppo_klpen": RecurrentPPOKLPenalty,
    **{f"losi_{algo}": cls for algo, cls in LOSI_ALGOS.items()},
    **{f"skill_{algo}": cls for algo, cls in SKILL_ALGOS.items()},
}
"""Algorithm key -> the class; run.json records the key (:func:`algo_key`)."""
POLICY_CLASSES = {
    "MlpPolicy": ActorCriticPolicy,
    "CnnPolicy": ActorCriticCnnPolicy,
    "MlpLstmPolicy": RecurrentActorCriticPolicy,
    "CnnLstmPolicy": RecurrentActorCriticCnnPolicy,
    "LosiPolicy": ActorCriticPolicy,  # with LosiExtractor as its features extractor (network_kwargs)
    "SkillPolicy": SkillPolicy,
}
"""``PPOConfig.policy`` -> the policy class (what ``PPO("MlpPolicy", ...)`` and friends resolve to)."""


def algo_key(ppo: PPOConfig) -> str:
    """The algorithm a policy trains with: ``ppo.algo``, prefixed recurrent_ for *LstmPolicy, losi_ for
    LosiPolicy and skill_ for SkillPolicy.

    :param ppo: the policy's PPO settings (its ``algo`` and ``policy``)
    :return: a key of :data:`ALGOS`, e.g. ``recurrent_ppo_klpen``
    """
    prefix = "recurrent_" if ppo.recurrent else "losi_" if ppo.losi else "skill_" if ppo.skilled else ""
    return prefix + ppo.algo


def network_kwargs(
    policy: str,
    net_arch: list[int],
    activation: str,
    lstm_hidden_size: int | None = None,
    losi: dict[str, Any] | None = None,
    skills: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``policy_kwargs`` of a network; run.json records these fields so a tournament rebuilds it.

    :param policy: a ``PPOConfig.policy`` name (:data:`selfplay.config.POLICY_TYPES`)
    :param net_arch: hidden layer sizes of the policy and value networks
    :param activation: hidden activation, a key of :data:`ACTIVATIONS` (``tanh`` or ``relu``)
    :param lstm_hidden_size: LSTM units, used by recurrent policies only; None leaves sb3-contrib's default (256)
    :param losi: LosiPolicy's encoder arguments (:func:`losi_sizes`), used by LosiPolicy only; None adds no
        LOSI extractor
    :param skills: SkillPolicy's arguments (:func:`skill_settings`), used by SkillPolicy only
    """
    kwargs: dict[str, Any] = {"net_arch": list(net_arch), "activation_fn": ACTIVATIONS[activation]}
    if policy in RECURRENT_POLICIES and lstm_hidden_size is not None:
        kwargs["lstm_hidden_size"] = int(lstm_hidden_size)
    if policy == "LosiPolicy" and losi is not None:
        kwargs |= {"features_extractor_class": LosiExtractor, "features_extractor_kwargs": dict(losi)}
    if policy == "SkillPolicy" and skills is not None:
        kwargs |= dict(skills)
    return kwargs


def skill_settings(skills: int, period: int, random_skill: bool) -> dict[str, Any]:
    """SkillPolicy's constructor arguments (for :func:`network_kwargs`).

    :param skills: M (``PPOConfig.skills``)
    :param period: k (``PPOConfig.skill_period``)
    :param random_skill: the ablation (``PPOConfig.random_skill``)
    """
    return {"skills": int(skills), "period": int(period), "random_skill": bool(random_skill)}


def skill_record(ppo: PPOConfig) -> dict[str, Any]:
    """What run.json records of a SkillPolicy's settings (``PolicyRecord``'s skill fields).

    :param ppo: the policy's PPO settings
    """
    return {
        "skills": ppo.skills,
        "skill_period": ppo.skill_period,
        "random_skill": ppo.random_skill,
        "skill_beta_m": ppo.skill_beta_m,
        "skill_beta_s": ppo.skill_beta_s,
    }


def losi_sizes(obs_space: spaces.Space, window: int, prototypes: int, encoder: str) -> dict[str, Any]:
    """LosiExtractor's arguments for a seat observing ``obs_space``.

    :param obs_space: the seat's own observation space (a vector Box; its flattened size is ``obs_dim``)
    :param window: transitions the encoder reads (``PPOConfig.context_window``)
    :param prototypes: prototypes of the InfoNCE loss (``PPOConfig.losi_prototypes``)
    :param encoder: what reads the window: ``gru`` or ``mlp`` (``PPOConfig.context_encoder``)
    :return: ``features_extractor_kwargs`` for :class:`selfplay.losi.LosiExtractor` (and :func:`network_kwargs`)
    """
    obs_dim = int(np.prod(obs_space.shape or ()))
    return {"obs_dim": obs_dim, "window": int(window), "prototypes": int(prototypes), "encoder": encoder}


def model_observation_space(ppo: PPOConfig, obs_space: spaces.Space, act_space: spaces.Space) -> spaces.Space:
    """What the policy observes of a seat with spaces ``obs_space``, ``act_space``: stacked frames, a LOSI
    window, a skill view, or the observation itself.

    :param ppo: the policy's PPO settings (``frame_stack``; ``context_window`` for LosiPolicy, ``skills`` for
        SkillPolicy)
    :param obs_space: the seat's own observation space, as the game gives it (pixels channel-last)
    :param act_space: the seat's action space (part of each transition of a LOSI window)
    """
    if ppo.skilled:
        return skill_observation_space(obs_space, ppo.skills)
    context = (ppo.context_window, act_space) if ppo.losi else None
    return policy_observation_space(obs_space, ppo.frame_stack, context)


class SpacesEnv(gym.Env):
    """Carries a seat's spaces so SB3 can size its model and buffers; the engine feeds the data.

    SB3's algorithms need an env at construction; ours are driven by
    ``selfplay.engine`` instead, so stepping this one is an error.

    :param observation_space: the space the model observes (:func:`model_observation_space`)
    :param action_space: the seat's action space
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        """A zero observation: SB3 resets its env once when it builds a model.

        :param seed: seeds the env's ``np_random`` (Gymnasium's ``reset``); the observation is zeros regardless
        :param options: ignored
        :return: (zeros of the observation space's shape and dtype, an empty info dict)
        """
        super().reset(seed=seed)
        space = self.observation_space
        assert space.shape is not None, "a seat's observations have a fixed shape"
        return np.zeros(space.shape, space.dtype), {}

    def step(self, action):
        """Never called: selfplay's engine steps the real games.

        :param action: ignored
        :raises RuntimeError: always
        """
        raise RuntimeError("SpacesEnv only carries spaces; selfplay's engine steps the real games")


def placeholder_vec_env(obs_space: spaces.Space, act_space: spaces.Space, n_envs: int) -> DummyVecEnv:
    """``n_envs`` :class:`SpacesEnv` of the seat's spaces in SB3's DummyVecEnv: what an SB3 model is built on.

    :param obs_space: the space the model observes (already :func:`model_observation_space`)
    :param act_space: the seat's action space
    :param n_envs: learning seats per engine step (game copies); sizes the model's rollout buffer
    """
    return DummyVecEnv([lambda: SpacesEnv(obs_space, act_space)] * n_envs)


def make_model(ppo: PPOConfig, obs_space, act_space, n_envs: int, seed: int, device: str = "cpu") -> OnPolicyAlgorithm:
    """A fresh PPO, PPOKLPenalty or RecurrentPPO for one policy, sized for ``n_envs`` learning seats per step,
    on torch ``device``.

    :param ppo: the policy's PPO settings: algorithm, network and hyperparameters
    :param obs_space: the seat's own observation space; pixel seats get the channel-first,
        ``ppo.frame_stack``-deep space the engine feeds (:func:`model_observation_space`)
    :param act_space: the seat's action space
    :param n_envs: learning seats per engine step (game copies); a rollout holds ``ppo.n_steps * n_envs`` samples
    :param seed: SB3's seed: seeds Python's, NumPy's and torch's global generators (the initial weights) and the
        action space
    :param device: torch device of the model, e.g. ``cpu`` or ``cuda``
    """
    extra: dict[str, Any] = {}
    if ppo.algo == "ppo_klpen":
        extra = {"kl_target": ppo.kl_target, "kl_beta": ppo.kl_beta, "kl_clip": ppo.kl_clip}
        extra["kl_tolerance"] = ppo.kl_tolerance
    losi = None
    if ppo.losi:
        extra |= {"nce_lambda_max": ppo.losi_lambda_max, "nce_beta": ppo.losi_beta}
        losi = losi_sizes(obs_space, ppo.context_window, ppo.losi_prototypes, ppo.context_encoder)
    skills = None
    if ppo.skilled:
        extra |= {"skill_beta_m": ppo.skill_beta_m, "skill_beta_s": ppo.skill_beta_s}
        skills = skill_settings(ppo.skills, ppo.skill_period, ppo.random_skill)
    policy: Any = "MlpPolicy" if ppo.losi else SkillPolicy if ppo.skilled else ppo.policy
    if ppo.explores:
        policy = EXPLORING_POLICIES[ppo.policy]  # checked by PPOConfig.check_actions: MlpPolicy or CnnPolicy
    return ALGOS[algo_key(ppo)](
        policy,
        placeholder_vec_env(model_observation_space(ppo, obs_space, act_space), act_space, n_envs),
        learning_rate=ppo.learning_rate,
        n_steps=ppo.n_steps,
        batch_size=ppo.batch_size,
        n_epochs=ppo.n_epochs,
        gamma=ppo.gamma,
        gae_lambda=ppo.gae_lambda,
        clip_range=ppo.clip_range,
        ent_coef=ppo.ent_coef,
        vf_coef=ppo.vf_coef,
        max_grad_norm=ppo.max_grad_norm,
        policy_kwargs=network_kwargs(ppo.policy, list(ppo.net_arch), ppo.activation, ppo.lstm_hidden_size, losi, skills)
        | {"optimizer_kwargs": FUSED_ADAM},
        seed=seed,
        device=device,
        verbose=0,
        **extra,
    )


def save_model(model: BaseAlgorithm, path: Path) -> None:
    """A plain SB3 zip (``PPO.load`` reads it), written atomically.

    :param model: the policy's SB3 model (weights, optimizer state and counters are saved)
    :param path: the zip to write; it appears only once complete
    """
    write_atomic(path, lambda tmp: model.save(tmp))


def load_model(path: Path, ppo: PPOConfig, obs_space, act_space, n_envs: int, device: str = "cpu") -> OnPolicyAlgorithm:
    """Resume a policy of our own run (trusted: SB3's loader unpickles its ``data``).

    :param path: the policy's zip in a checkpoint (:func:`save_model`)
    :param ppo: the policy's PPO settings, which pick the algorithm class and the observed space
    :param obs_space: the seat's own observation space (as for :func:`make_model`)
    :param act_space: the seat's action space
    :param n_envs: learning seats per engine step (game copies) of the resumed run
    :param device: torch device to load the model on, e.g. ``cpu`` or ``cuda``
    """
    env = placeholder_vec_env(model_observation_space(ppo, obs_space, act_space), act_space, n_envs)
    return ALGOS[algo_key(ppo)].load(path, env=env, device=device)


def start_skills_from(model: OnPolicyAlgorithm, path: Path, device: str = "cpu") -> None:
    """Start a SkillPolicy model from an MlpPolicy checkpoint of the same seat and hidden layers (an imitation
    foundation): the actor's and the critic's first layers get the checkpoint's weights for ``o_t`` and zeros for
    the skill's embedding and the decision flag, so the policy acts as the checkpoint did whatever its skill; every
    other layer is copied as it is, and so is the checkpoint's Adam state, widened the same way (the skills'
    embedding, the selector and the discriminator start fresh). A plain SCT arm from the same checkpoint then
    starts from the same weights and optimizer.

    :param model: the fresh model of a SkillPolicy (:func:`make_model`)
    :param path: the MlpPolicy's SB3 zip; only its ``policy.pth`` and ``policy.optimizer.pth`` are read
    :param device: torch device to load onto
    """
    _, params, _ = load_from_zip_file(path, load_data=False, device=device)
    theirs: dict[str, torch.Tensor] = dict(params["policy"])
    their_adam: dict[str, Any] = dict(params["policy.optimizer"])
    policy = model.policy
    assert isinstance(policy, SkillPolicy)
    mine = policy.state_dict()
    widened = {name: _widen(mine[name], value) for name, value in theirs.items()}
    policy.load_state_dict(mine | widened, strict=True)
    names = [name for name, _ in policy.named_parameters()]
    adam = policy.optimizer.state_dict()
    for k, name in enumerate(list(theirs)):  # an MlpPolicy has no buffers: its state dict is its parameters
        state = their_adam["state"].get(k)
        if state is not None:
            moments = {key: _widen(mine[name], v) if key.startswith("exp_avg") else v for key, v in state.items()}
            adam["state"][names.index(name)] = moments
    policy.optimizer.load_state_dict(adam)


def _widen(target: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
    """``value`` in ``target``'s shape: itself, or a first layer's columns followed by zeros for the new inputs."""
    if target.shape == value.shape:
        return value.clone()
    if target.dim() != 2 or target.shape[0] != value.shape[0] or value.shape[1] > target.shape[1]:
        raise ValueError(f"weights of shape {tuple(value.shape)} do not widen into {tuple(target.shape)}")
    out = torch.zeros_like(target)
    out[:, : value.shape[1]] = value
    return out


def raise_action_std(policy: BasePolicy, floor: float) -> None:
    """Raise a Gaussian policy's action std to at least ``floor`` in every dimension, in place; a policy of
    discrete actions, or ``floor`` 0, is left as it is.

    :param policy: an SB3 policy; only one with a diagonal Gaussian action distribution (Box actions) changes
    :param floor: the least std, in action units (``PPOConfig.clone_std_floor``); 0 leaves it as it is
    """
    log_std = getattr(policy, "log_std", None)
    if floor > 0 and isinstance(getattr(policy, "action_dist", None), DiagGaussianDistribution):
        assert isinstance(log_std, torch.nn.Parameter)
        with torch.no_grad():
            log_std.clamp_(min=float(np.log(floor)))


def snapshot(policy: BasePolicy) -> BasePolicy:
    """A frozen deep copy: later updates of ``policy`` never reach it.

    Rebuilt from the constructor arguments and a copied state dict (``deepcopy``
    of a policy that has trained trips over non-leaf tensors it caches).

    :param policy: an SB3 or sb3-contrib (recurrent) policy to copy
    :return: a policy of the same class on the same device, in eval mode, with no parameter requiring grad
    """
    params = sb3_internals.constructor_parameters(policy)
    if isinstance(policy, RecurrentActorCriticPolicy):  # sb3-contrib leaves its LSTM arguments out of these
        lstm = policy.lstm_actor
        params |= {
            "lstm_hidden_size": lstm.hidden_size,
            "n_lstm_layers": lstm.num_layers,
            "shared_lstm": policy.shared_lstm,
            "enable_critic_lstm": policy.enable_critic_lstm,
            "lstm_kwargs": policy.lstm_kwargs,
        }
    frozen = type(policy)(**params)
    frozen.load_state_dict(copy.deepcopy(policy.state_dict()))
    frozen.to(policy.device)
    frozen.set_training_mode(False)
    for p in frozen.parameters():
        p.requires_grad_(False)
    return frozen


class RecurrentActor:
    """A recurrent policy acting (not learning) in many episodes at once: one LSTM state per stream.

    A stream is one seat of one game (a game copy in training, a game in a
    tournament); its state is zeros at :meth:`start` and carried from one
    :meth:`predict` to the next. Streams are any hashable keys.

    :param policy: the sb3-contrib recurrent policy that acts; it is not copied, so its updates reach the actor
    """

    def __init__(self, policy: RecurrentActorCriticPolicy):
        self.policy = policy
        self.zeros = np.zeros((policy.lstm_actor.num_layers, policy.lstm_actor.hidden_size), dtype=np.float32)
        self.states: dict[Any, tuple[np.ndarray, np.ndarray]] = {}
        """stream -> (h, c) of shape (layers, hidden) after its last step; absent: a new episode."""

    def start(self, streams) -> None:
        """New episodes in ``streams``: their next step starts from a zero LSTM state.

        :param streams: iterable of stream keys (hashable); keys never seen before are fine
        """
        for s in streams:
            self.states.pop(s, None)

    def predict(self, observation: np.ndarray, deterministic: bool = False, streams=None) -> tuple[np.ndarray, None]:
        """Actions for a batch (B, ...) of ``streams``, advancing their states.

        :param observation: a batch (B, ...) of observations in the space the policy observes, one per stream
        :param deterministic: pick the greedy action instead of sampling
        :param streams: B stream keys, in the batch's order; None means 0..B-1
        :return: (the actions, shape (B, ...), None), as SB3's ``predict`` without a state
        """
        streams = list(range(len(observation))) if streams is None else list(streams)
        hidden = [self.states.get(s, (self.zeros, self.zeros)) for s in streams]
        h = np.stack([x[0] for x in hidden], axis=1)  # (layers, B, hidden)
        c = np.stack([x[1] for x in hidden], axis=1)
        starts = np.array([s not in self.states for s in streams], dtype=np.float32)
        actions, state = self.policy.predict(
            observation, state=(h, c), episode_start=starts, deterministic=deterministic
        )
        assert state is not None  # a recurrent policy returns its (h, c)
        h, c = state
        for i, s in enumerate(streams):
            self.states[s] = (h[:, i], c[:, i])
        return actions, None
