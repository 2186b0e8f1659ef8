"""Training throughput: our lander SCT (4 learners on one game) against SB3 PPO on LunarLander-v3.

    python benchmarks/train_speed.py [--timesteps 16384] [--n-envs 4]

Both use the same PPO hyperparameters (SB3's defaults, seed 004's Table 1),
the same n_envs and one torch thread, measured in one run. Agent-samples
learned per second: SB3 learns one sample per env step; SCT learns four (one
per lander). Prints ``RATIO sct_vs_sb3_ppo=<ours / SB3's>``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch


def sb3_samples_per_second(timesteps: int, n_envs: int) -> float:
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    vec = DummyVecEnv([lambda: gym.make("LunarLander-v3")] * n_envs)
    model = PPO("MlpPolicy", vec, seed=0, device="cpu")
    start = time.perf_counter()
    model.learn(timesteps)
    return model.num_timesteps / (time.perf_counter() - start)


def sct_samples_per_second(timesteps: int, n_envs: int) -> float:
    from selfplay.config import TrainConfig
    from selfplay.train import train

    cfg = TrainConfig(paradigm="sct", timesteps=timesteps, n_envs=n_envs)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        train(cfg, out=Path(tmp) / "run", progress=False)
        elapsed = time.perf_counter() - start
    return 4 * timesteps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=16384, help="env steps for each side")
    parser.add_argument("--n-envs", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(1)
    sb3 = sb3_samples_per_second(args.timesteps, args.n_envs)
    ours = sct_samples_per_second(args.timesteps, args.n_envs)
    print(f"SB3 PPO on LunarLander-v3: {sb3:,.0f} samples/s; lander SCT, 4 learners: {ours:,.0f} agent-samples/s")
    print(f"RATIO sct_vs_sb3_ppo={ours / sb3:.2f}")


if __name__ == "__main__":
    main()
