"""Env stepping speed against Gymnasium's Box2D baselines, measured in one run.

multilander (4 landers) against LunarLander-v3 (one lander); multiracing with
2 cars (pixel observations for both, then vector) against CarRacing-v3 (one
car, 96x96 pixels).

    python benchmarks/env_speed.py [--seconds 3] [--rounds 5]

Each env steps with uniformly random actions drawn beforehand from a seeded
generator (so the action draw costs nothing for either side), resetting at
episode ends. Rounds alternate between the envs and the ratio of medians is
printed, so machine noise hits both sides alike. Needs the ``bench`` extra.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def steps_per_second(reset, step, actions, seconds: float) -> float:
    reset()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for a in actions:
            if step(a):
                reset()
        n += len(actions)
    return n / (time.perf_counter() - start)


def multilander_case(rng):
    from envs import multilander_v0

    env = multilander_v0.parallel_env(frame_skip=1)  # one physics step per env step, as LunarLander's
    seeds = iter(range(10**9))
    agents = env.possible_agents
    draws = np.stack([rng.integers(0, env.action_space(a).n, size=4096) for a in agents], axis=1).tolist()
    actions = [dict(zip(agents, row)) for row in draws]

    def step(a):
        env.step(a)
        return not env.agents

    return (lambda: env.reset(seed=next(seeds))), step, actions


def lunarlander_case(rng):
    import gymnasium as gym

    env = gym.make("LunarLander-v3")
    seeds = iter(range(10**9))
    actions = rng.integers(0, 4, size=4096).tolist()

    def step(a):
        _, _, term, trunc, _ = env.step(a)
        return term or trunc

    return (lambda: env.reset(seed=next(seeds))), step, actions


def multiracing_case(obs_type: str):
    def make(rng):
        from envs import multiracing_v0

        env = multiracing_v0.parallel_env(num_cars=2, obs_type=obs_type)
        seeds = iter(range(10**9))
        draws = rng.uniform([-1, 0, 0], [1, 1, 1], size=(4096, 2, 3)).astype(np.float32)
        actions = [{"car_0": d[0], "car_1": d[1]} for d in draws]

        def step(a):
            env.step(a)
            return not env.agents

        return (lambda: env.reset(seed=next(seeds))), step, actions

    return make


def carracing_case(rng):
    import gymnasium as gym

    env = gym.make("CarRacing-v3")
    seeds = iter(range(10**9))
    actions = list(rng.uniform([-1, 0, 0], [1, 1, 1], size=(4096, 3)).astype(np.float32))

    def step(a):
        _, _, term, trunc, _ = env.step(a)
        return term or trunc

    return (lambda: env.reset(seed=next(seeds))), step, actions


CASES = {
    "multilander": multilander_case,
    "lunarlander": lunarlander_case,
    "multiracing_pixels": multiracing_case("pixels"),
    "multiracing_vector": multiracing_case("vector"),
    "carracing": carracing_case,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="seconds per env per round")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    cases = {name: make(rng) for name, make in CASES.items()}
    speeds: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.rounds):
        for name, (reset, step, actions) in cases.items():
            speeds[name].append(steps_per_second(reset, step, actions, args.seconds))
    medians = {name: statistics.median(v) for name, v in speeds.items()}
    for name, v in medians.items():
        print(f"{name}: {v:,.0f} steps/s (median of {args.rounds})")
    print(f"RATIO multilander_vs_lunarlander={medians['multilander'] / medians['lunarlander']:.2f}")
    for obs in ("pixels", "vector"):
        print(f"RATIO multiracing_{obs}_vs_carracing={medians[f'multiracing_{obs}'] / medians['carracing']:.2f}")


if __name__ == "__main__":
    main()
