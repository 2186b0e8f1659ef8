"""What PPO learns through the engine on the lander: a fresh descender does not learn to leave the arena.

Slow-ish (trainings of 41k and 20k env steps, one process each, both at once); the learning benchmarks
(benchmarks/learning.py) hold the longer proof over seeds.
"""

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import pytest
from stable_baselines3.common.logger import configure

from envs import multilander_v0
from envs.multilander import multilander as ml
from selfplay.config import PPOConfig
from selfplay.engine import Engine
from selfplay.paradigms import seat_alone
from selfplay.policies import make_model

SEAT = "red_descender"
CASES = {
    "default game": (40_960, {}),
    "paper reward at 100 Hz": (20_480, {"reward_shape": "paper", "frame_skip": 1}),
}
"""Each case's budget (whole 2048-step rollouts: the default PPO's updates) and game options."""


def trained_descender(steps: int, options: dict):
    """A default PPO descender trained alone (others noop, own reward) for ``steps`` env steps."""
    probe = multilander_v0.parallel_env(**options)
    paradigm = seat_alone(list(ml.AGENTS), SEAT, "d", steps, {"reward": "own"})
    model = make_model(PPOConfig(), probe.observation_space(SEAT), probe.action_space(SEAT), 1, seed=0)
    model.set_logger(configure(None, []))
    Engine("lander", paradigm, {"d": model}, 1, seed=0, env_options=options, normalize_reward={"d": True}).run()
    return model


def share_of_episodes_leaving(model, options: dict, episodes: int = 20) -> float:
    env = multilander_v0.parallel_env(reward="own", **options)
    left = 0
    for k in range(episodes):
        obs, _ = env.reset(seed=10_000 + k)
        out = False
        while env.agents:
            action = int(model.predict(obs[SEAT], deterministic=True)[0])
            obs, *_ = env.step(dict.fromkeys(ml.AGENTS, 0) | {SEAT: action})
            out |= env.out_of_bounds()[0]
        left += out
    return left / episodes


def share_leaving_after_training(case: str) -> float:
    """Train ``case``'s descender and measure it (in a worker process: one torch thread, as training runs)."""
    import torch

    torch.set_num_threads(1)
    steps, options = CASES[case]
    return share_of_episodes_leaving(trained_descender(steps, options), options)


@pytest.fixture(scope="module")
def shares(request) -> dict[str, float]:
    """The share of games leaving the arena for every selected case, their trainings run side by side."""
    cases = [
        item.callspec.params["case"]
        for item in request.session.items
        if getattr(item, "obj", None) is test_a_fresh_descender_does_not_learn_to_leave_the_arena
    ]
    with ProcessPoolExecutor(len(cases), mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {case: pool.submit(share_leaving_after_training, case) for case in cases}
        return {case: future.result() for case, future in futures.items()}


@pytest.mark.parametrize("case", list(CASES))
def test_a_fresh_descender_does_not_learn_to_leave_the_arena(case, shares):
    """Default game after 40,960 steps (20 updates): (almost) never out. Seed 0 measured left in 0-5% of these
    games from 36,864 steps on, after 10-45% in the updates before: the budget is past that dip, not near it.
    Seed 004's literal reward at 100 Hz: by 20,480 steps it has learned to fly out (the cause); seed 0 measured
    leaving in 100% of games from 18,432 steps on."""
    share = shares[case]
    if case == "paper reward at 100 Hz":
        assert share >= 0.9, share
    else:
        assert share <= 0.1, share
