"""Creating, saving and loading the SB3 models behind each policy of a run."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import DummyVecEnv

from selfplay.atomic import write_atomic
from selfplay.config import PPOConfig
from selfplay.ppo_klpen import PPOKLPenalty

ACTIVATIONS = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}
ALGOS = {"ppo": PPO, "ppo_klpen": PPOKLPenalty}
"""``PPOConfig.algo`` -> the SB3 class; run.json records the key."""


class SpacesEnv(gym.Env):
    """Carries a seat's spaces so SB3 can size its model and buffers; the engine feeds the data.

    SB3's algorithms need an env at construction; ours are driven by
    ``selfplay.engine`` instead, so stepping this one is an error.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(self.observation_space.shape, self.observation_space.dtype), {}

    def step(self, action):
        raise RuntimeError("SpacesEnv only carries spaces; selfplay's engine steps the real games")


def placeholder_vec_env(obs_space: spaces.Space, act_space: spaces.Space, n_envs: int) -> DummyVecEnv:
    return DummyVecEnv([lambda: SpacesEnv(obs_space, act_space)] * n_envs)


def make_model(ppo: PPOConfig, obs_space, act_space, n_envs: int, seed: int) -> PPO:
    """A fresh SB3 PPO (or PPOKLPenalty) for one policy, sized for ``n_envs`` learning seats per step."""
    extra = {"kl_target": ppo.kl_target, "kl_beta": ppo.kl_beta, "kl_clip": ppo.kl_clip} if ppo.algo == "ppo_klpen" else {}
    return ALGOS[ppo.algo](
        "MlpPolicy",
        placeholder_vec_env(obs_space, act_space, n_envs),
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
        policy_kwargs={"net_arch": list(ppo.net_arch), "activation_fn": ACTIVATIONS[ppo.activation]},
        seed=seed,
        device="cpu",
        verbose=0,
        **extra,
    )


def save_model(model: PPO, path: Path) -> None:
    """A plain SB3 zip (``PPO.load`` reads it), written atomically."""
    write_atomic(path, lambda tmp: model.save(tmp))


def load_model(path: Path, obs_space, act_space, n_envs: int, algo: str = "ppo") -> PPO:
    """Resume a policy of our own run (trusted: SB3's loader unpickles its ``data``)."""
    return ALGOS[algo].load(path, env=placeholder_vec_env(obs_space, act_space, n_envs), device="cpu")


def snapshot(policy: BasePolicy) -> BasePolicy:
    """A frozen deep copy: later updates of ``policy`` never reach it.

    Rebuilt from the constructor arguments and a copied state dict (``deepcopy``
    of a policy that has trained trips over non-leaf tensors it caches).
    """
    frozen = type(policy)(**policy._get_constructor_parameters())
    frozen.load_state_dict(copy.deepcopy(policy.state_dict()))
    frozen.to(policy.device)
    frozen.set_training_mode(False)
    for p in frozen.parameters():
        p.requires_grad_(False)
    return frozen


def space_signature(space: spaces.Space) -> dict[str, Any]:
    """What must match for a checkpoint to play a seat: kind, shape, size, dtype and bounds."""
    sig: dict[str, Any] = {"type": type(space).__name__, "shape": list(space.shape or ())}
    if isinstance(space, spaces.Discrete):
        sig |= {"n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.Box):
        sig |= {"dtype": str(space.dtype), "low": space.low.ravel().tolist(), "high": space.high.ravel().tolist()}
    return sig
