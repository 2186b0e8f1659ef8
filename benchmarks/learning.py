"""Can PPO learn the descender's task? ``single`` training against the scripted baseline.

    python benchmarks/learning.py [--timesteps 200000] [--episodes 20]

Trains a descender alone (the other landers noop, own reward) through
selfplay's engine with the default PPO settings, then evaluates it
deterministically on seeded episodes next to the heuristic and noop
descenders, and prints ``RATIO descender_ppo_vs_heuristic=<(ppo - noop) /
(heuristic - noop)>`` on mean episode reward.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from envs import multilander_v0
from envs.controllers import NoopController
from envs.multilander.heuristic import HeuristicDescender
from selfplay.config import TrainConfig
from selfplay.engine import Engine
from selfplay.paradigms import build_paradigm
from selfplay.policies import make_model
from selfplay.train import Plan

SEAT = "red_descender"


def evaluate(controller, seeds) -> float:
    env = multilander_v0.parallel_env(reward="own")
    totals = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total = 0.0
        while env.agents:
            actions = dict.fromkeys(env.possible_agents, 0)
            actions[SEAT] = int(np.asarray(controller.predict(obs[SEAT], deterministic=True)[0]))
            obs, r, *_ = env.step(actions)
            total += r[SEAT]
        totals.append(total)
    return float(np.mean(totals))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=200_000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", action="append", default=[], metavar="ppo.KEY=VALUE", help="PPO overrides")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    from selfplay.config import apply_sets

    data = apply_sets({"paradigm": "single", "timesteps": args.timesteps, "n_envs": args.n_envs, "seed": args.seed}, args.set)
    cfg = TrainConfig.from_dict(data)
    plan = Plan(cfg)
    paradigm = build_paradigm(cfg, list(multilander_v0.parallel_env().possible_agents))
    descender_phase = dataclasses.replace(paradigm.phases[0], steps=args.timesteps)
    paradigm = dataclasses.replace(paradigm, phases=(descender_phase,), policies={"descender": SEAT})
    model = make_model(cfg.ppo, *plan.spaces["descender"], cfg.n_envs, seed=cfg.seed)
    with tempfile.TemporaryDirectory() as tmp:
        from selfplay.logs import policy_logger

        model.set_logger(policy_logger(Path(tmp), tensorboard=False))
        start = time.perf_counter()
        Engine(
            "lander", paradigm, {"descender": model}, cfg.n_envs, seed=cfg.seed,
            normalize_reward={"descender": cfg.ppo.normalize_reward},
        ).run()
        print(f"trained {args.timesteps} env steps in {time.perf_counter() - start:.0f} s")
    env = multilander_v0.parallel_env()
    spaces = env.observation_space(SEAT), env.action_space(SEAT)
    seeds = range(10_000, 10_000 + args.episodes)
    ppo = evaluate(model, seeds)
    heuristic = evaluate(HeuristicDescender(*spaces), seeds)
    noop = evaluate(NoopController(*spaces), seeds)
    print(f"mean episode reward: ppo {ppo:.0f}, heuristic {heuristic:.0f}, noop {noop:.0f}")
    print(f"RATIO descender_ppo_vs_heuristic={(ppo - noop) / (heuristic - noop):.2f}")


if __name__ == "__main__":
    main()
