"""Training throughput and startup, each against a baseline measured in the same run.

    python benchmarks/train_speed.py [--parts game,startup,sb3] [--timesteps 262144] [--set KEY=VALUE ...]

``game``: ``selfplay train`` on its defaults (plus any ``--set``), lander SCT
and racing SCT on vector observations (2 cars), against the game alone
(every seat random, the default options, one process): ``RATIO
sct_vs_env_alone`` and ``RATIO racing_sct_vs_env_alone`` are the training's
env steps per second, start to end (imports excepted, startup included), over
the game's own. Each training's seconds per env step are split into its
phases: act (every seat's actions), env (the games' step), update (PPO, the
part this process waited for), rest (recording, logging, checkpoints,
startup).

``startup``: a ``selfplay train --timesteps 256`` command's seconds from its
launch to its first env step, against ``python -c "import torch,
stable_baselines3"``, each the median of ``--rounds`` launches taken in turn:
``RATIO startup_vs_import``.

``sb3``: our lander SCT (4 learners on one game) against SB3 PPO on
LunarLander-v3 with the same PPO hyperparameters (SB3's defaults, seed 004's
Table 1), the same ``--n-envs`` and one torch thread per process. Agent-samples
learned per second: SB3 learns one sample per env step; SCT learns four (one
per lander). SCT runs twice: with its updates in this process (``--workers
1``) and on the default path (one update process per core,
:mod:`selfplay.updates`): ``RATIO sct_in_process_vs_sb3_ppo`` and ``RATIO
sct_vs_sb3_ppo`` (ours / SB3's). A third SCT run, on the default path, gives
every learner a LOSI policy (:mod:`selfplay.losi`: its GRU encodes the last
``context_window`` transitions at every act and every minibatch): ``RATIO
losi_vs_ppo_env_steps`` is its env steps/s over the MLP run's, and its phase
split says where the rest goes. The LOSI run's split ends with its GRU alone,
timed here on the same window sizes: ``(GRU act`` (the forward pass over each
act's windows) and ``(GRU update`` (forward and backward over every minibatch
of every epoch, over the update processes). Exact training runs the GRU over
each sample's whole window (the window is its state), so that much stays
whatever else gets faster: ``RATIO losi_ceiling_vs_ppo_env_steps`` is the
ratio LOSI would reach if everything but its GRU cost what the MLP run costs.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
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


RACING_VECTOR = {"num_cars": 2, "obs_type": "vector"}
FIRST_STEP = """
import sys, time
import selfplay.engine as engine
step = engine.Engine._step
def first(self, *args):
    print("FIRST", time.time(), flush=True)
    engine.Engine._step = step
    return step(self, *args)
engine.Engine._step = first
from selfplay.commands.cli import main
sys.exit(main(sys.argv[1:]))
"""
"""A ``selfplay`` command that prints the wall time of its first env step (the engine's step, wrapped once)."""


def game_alone_steps_per_second(env: str, options: dict, seconds: float = 10.0) -> float:
    """The game's own env steps per second: one copy in this process, every seat acting at random (actions drawn
    beforehand from a seeded generator), restarting at episode ends as a training does."""
    from selfplay.games import GameFactory, Games

    games = Games(GameFactory(env, options), 1, base_seed=0)
    rng = np.random.default_rng(0)
    for space in games.action_spaces.values():
        space.seed(int(rng.integers(2**31)))
    actions = [[{s: space.sample() for s, space in games.action_spaces.items()}] for _ in range(4096)]
    games.reset()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for a in actions:
            games.step(a)
        n += len(actions)
    elapsed = time.perf_counter() - start
    games.close()
    return n / elapsed


def training_steps_per_second(env: str, options: dict, sets: list[str], timesteps: int) -> tuple[float, dict]:
    """A ``selfplay train`` run's env steps per second over its whole ``train()`` call (defaults plus ``sets``),
    and the seconds per env step of each phase."""
    from selfplay.commands.train import train
    from selfplay.config import TrainConfig, apply_sets

    cfg = TrainConfig.from_dict(apply_sets({"env": env, "env_options": options, "timesteps": timesteps}, sets))
    engines: list = []
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        hooks = {"on_step": [lambda engine: engines.append(engine) if not engines else None]}
        train(cfg, out=Path(tmp) / "run", progress=False, hooks=hooks, device="cpu")
        elapsed = time.perf_counter() - start
    times = engines[0].timings
    phases = {"act": times.act, "env": times.env, "update": times.update}
    phases["rest"] = elapsed - sum(phases.values())
    return timesteps / elapsed, {k: v / timesteps for k, v in phases.items()}


def part_game(args) -> None:
    for label, env, options in (("sct", "lander", {}), ("racing_sct", "racing", RACING_VECTOR)):
        alone = game_alone_steps_per_second(env, options)
        speed, phases = training_steps_per_second(env, options, ["paradigm=sct", *args.set], args.timesteps)
        split = "  ".join(f"{k} {v * 1e6:.0f}" for k, v in phases.items())
        settings = f" with {' '.join(args.set)}" if args.set else ""
        print(
            f"{env} alone: {alone:,.0f} env steps/s; SCT on the defaults{settings}: "
            f"{speed:,.0f} env steps/s; "
            f"us per env step: {split}",
            flush=True,
        )
        print(f"RATIO {label}_vs_env_alone={speed / alone:.2f}", flush=True)


def _launch_seconds(command: list[str]) -> float:
    start = time.time()
    subprocess.run(command, check=True, capture_output=True)
    return time.time() - start


def _first_step_seconds(out: Path) -> float:
    start = time.time()
    args = ["train", "--timesteps", "256", "--out", str(out), "--no-progress"]
    done = subprocess.run([sys.executable, "-c", FIRST_STEP, *args], check=True, capture_output=True, text=True)
    first = next(float(line.split()[1]) for line in done.stdout.splitlines() if line.startswith("FIRST"))
    return first - start


def part_startup(args) -> None:
    imports, firsts = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            imports.append(_launch_seconds([sys.executable, "-c", "import torch, stable_baselines3"]))
            firsts.append(_first_step_seconds(Path(tmp) / f"run{k}"))
    imp, first = statistics.median(imports), statistics.median(firsts)
    print(
        f"import torch, stable_baselines3: {imp:.2f} s; selfplay train to its first env step: {first:.2f} s "
        f"(medians of {args.rounds})",
        flush=True,
    )
    print(f"RATIO startup_vs_import={first / imp:.2f}", flush=True)


def part_sb3(args) -> None:
    sb3 = sb3_samples_per_second(args.sb3_timesteps, args.n_envs)
    print(f"SB3 PPO on LunarLander-v3: {sb3:,.0f} samples/s ({1e6 / sb3:.0f} us per sample)")
    speeds: dict[str, float] = {}
    splits: dict[str, dict[str, float]] = {}
    for label, workers, policy in (
        ("in_process", 1, "MlpPolicy"),
        ("default", None, "MlpPolicy"),
        ("losi", None, "LosiPolicy"),
    ):
        speeds[label], splits[label] = sct_samples_per_second(args.sb3_timesteps, args.n_envs, workers, policy)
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


PARTS = {"game": part_game, "startup": part_startup, "sb3": part_sb3}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", default="game,startup,sb3", help="comma-separated: game, startup, sb3")
    parser.add_argument("--timesteps", type=int, default=262_144, help="env steps of each game training")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a setting of the trainings")
    parser.add_argument("--rounds", type=int, default=5, help="launches of each startup command")
    parser.add_argument(
        "--sb3-timesteps", type=int, default=49152, help="sb3 part: env steps of each run (SCT: 4 agent-samples each)"
    )
    parser.add_argument("--n-envs", type=int, default=4, help="sb3 part: copies of each game")
    args = parser.parse_args()
    parts = args.parts.split(",")
    if unknown := set(parts) - set(PARTS):
        parser.error(f"unknown part {', '.join(sorted(unknown))}; choose from {', '.join(PARTS)}")
    torch.set_num_threads(1)
    for part in parts:
        PARTS[part](args)


if __name__ == "__main__":
    main()
