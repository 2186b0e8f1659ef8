"""Training throughput: our lander SCT (4 learners on one game) against SB3 PPO on LunarLander-v3.

    python benchmarks/train_speed.py [--timesteps 49152] [--n-envs 4]

Both use the same PPO hyperparameters (SB3's defaults, seed 004's Table 1),
the same n_envs and one torch thread per process, measured in one run.
Agent-samples learned per second: SB3 learns one sample per env step; SCT
learns four (one per lander). SCT runs twice: with its updates in this
process (``--workers 1``) and on the default path (one update process per
core, :mod:`selfplay.updates`). Prints each run's time per agent-sample of
the loop's phases (acting, env, PPO update), then
``RATIO sct_in_process_vs_sb3_ppo`` and ``RATIO sct_vs_sb3_ppo`` (ours / SB3's).
A third SCT run, on the default path, gives every learner a LOSI policy
(:mod:`selfplay.losi`: its GRU encodes the last ``context_window`` transitions
at every act and every minibatch): ``RATIO losi_vs_ppo_env_steps`` is its env
steps/s over the MLP run's, and its phase split says where the rest goes.
The LOSI run's split ends with its GRU alone, timed here on the same window
sizes: ``(GRU act`` (the forward pass over each act's windows) and ``(GRU
update`` (forward and backward over every minibatch of every epoch, over the
update processes). Exact training runs the GRU over each sample's whole
window (the window is its state), so that much stays whatever else gets
faster: ``RATIO losi_ceiling_vs_ppo_env_steps`` is the ratio LOSI would reach
if everything but its GRU cost what the MLP run costs.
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


def sct_samples_per_second(
    timesteps: int, n_envs: int, workers: int | None, policy: str = "MlpPolicy"
) -> tuple[float, dict[str, float]]:
    """Agent-samples learned per second, and the seconds per agent-sample of each phase of the loop (with a LOSI
    policy, also of its GRU alone: :func:`encoder_seconds_per_agent_sample`)."""
    from selfplay.commands.train import train
    from selfplay.config import PPOConfig, TrainConfig

    cfg = TrainConfig(paradigm="sct", timesteps=timesteps, n_envs=n_envs, ppo=PPOConfig(policy=policy))
    engines: list = []
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        hooks = {"on_step": [lambda engine: engines.append(engine) if not engines else None]}
        train(cfg, out=Path(tmp) / "run", progress=False, hooks=hooks, device="cpu", workers=workers)
        elapsed = time.perf_counter() - start
    samples = 4 * timesteps
    times = engines[0].timings
    phases = {"act": times.act, "env": times.env, "update": times.update, "(here": engines[0].updates.seconds_here}
    phases["rest"] = elapsed - phases["act"] - phases["env"] - phases["update"]
    phases = {k: v / samples for k, v in phases.items()}
    if policy == "LosiPolicy":
        phases["(GRU act"], phases["(GRU update"] = encoder_seconds_per_agent_sample(engines[0], n_envs)
    return samples / elapsed, phases


def encoder_seconds_per_agent_sample(engine, n_envs: int, minibatches: int = 50) -> tuple[float, float]:
    """What a LOSI learner's GRU alone costs per agent-sample, measured here: (acting: one forward pass over the
    window of each of its ``n_envs`` seats, shared by them; training: forward and backward over a minibatch of
    windows, ``n_epochs`` times per sample, spread over the update processes as the run spread its learners)."""
    learner = next(iter(engine.learners.values()))
    model = learner.model
    gru = model.policy.features_extractor.gru
    width = model.policy.features_extractor.window

    def seconds(windows: torch.Tensor, backward: bool, repeats: int) -> float:
        start = time.perf_counter()
        for _ in range(repeats):
            with torch.set_grad_enabled(backward):
                _, hidden = gru(windows)
                if backward:
                    hidden.sum().backward()
        return (time.perf_counter() - start) / repeats

    acting = seconds(torch.randn(n_envs, width, gru.input_size), False, 20 * minibatches) / n_envs
    training = seconds(torch.randn(model.batch_size, width, gru.input_size), True, minibatches)
    return acting, training * model.n_epochs / model.batch_size / engine.updates.workers


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--timesteps", type=int, default=49152, help="env steps of each run (SCT: of the game, 4 agent-samples each)"
    )
    parser.add_argument("--n-envs", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(1)
    sb3 = sb3_samples_per_second(args.timesteps, args.n_envs)
    print(f"SB3 PPO on LunarLander-v3: {sb3:,.0f} samples/s ({1e6 / sb3:.0f} us per sample)")
    speeds: dict[str, float] = {}
    splits: dict[str, dict[str, float]] = {}
    for label, workers, policy in (
        ("in_process", 1, "MlpPolicy"),
        ("default", None, "MlpPolicy"),
        ("losi", None, "LosiPolicy"),
    ):
        speeds[label], splits[label] = sct_samples_per_second(args.timesteps, args.n_envs, workers, policy)
        split = "  ".join(f"{k} {v * 1e6:.0f}" for k, v in splits[label].items())
        print(
            f"lander SCT, 4 {policy} learners, {label} updates: {speeds[label]:,.0f} agent-samples/s; "
            f"us per agent-sample: {split}",
            flush=True,
        )
    print(f"RATIO sct_in_process_vs_sb3_ppo={speeds['in_process'] / sb3:.2f}")
    print(f"RATIO sct_vs_sb3_ppo={speeds['default'] / sb3:.2f}")
    print(f"RATIO losi_vs_ppo_env_steps={speeds['losi'] / speeds['default']:.2f}")
    mlp, losi = 1 / speeds["default"], splits["losi"]  # seconds per agent-sample
    print(f"RATIO losi_ceiling_vs_ppo_env_steps={mlp / (mlp + losi['(GRU act'] + losi['(GRU update']):.2f}")


if __name__ == "__main__":
    main()
