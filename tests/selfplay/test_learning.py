"""What PPO learns through the engine on the lander: a fresh descender does not learn to leave the arena.

Slow-ish (trainings of 41k and 10k env steps, two minutes and half a minute of one core): each is computed once
(tests/conftest.py, ``SharedJobs``) in whichever test process runs it, beside the other tests. The learning
benchmarks (benchmarks/learning.py) hold the longer proof over seeds.
"""

from collections.abc import Callable

import pytest
from stable_baselines3.common.logger import configure

from envs import multilander_v0
from envs.multilander import multilander as ml
from selfplay.config import PPOConfig
from selfplay.engine import Engine
from selfplay.paradigms import seat_alone
from selfplay.policies import make_model
from tests.conftest import selected

SEAT = "red_descender"
CASES = {
    "default game": (40_960, {}, 1),
    "paper reward at 100 Hz": (10_240, {"reward_shape": "paper", "frame_skip": 1}, 0),
}
"""Each case's budget in env steps, its game options and its training seed, the longest training first."""


def trained_descender(steps: int, options: dict, seed: int):
    """A default PPO descender trained alone (others noop, own reward) for ``steps`` env steps."""
    probe = multilander_v0.parallel_env(**options)
    paradigm = seat_alone(list(ml.AGENTS), SEAT, "d", steps, {"reward": "own"})
    model = make_model(PPOConfig(), probe.observation_space(SEAT), probe.action_space(SEAT), 1, seed=seed)
    model.set_logger(configure(None, []))
    Engine("lander", paradigm, {"d": model}, 1, seed=seed, env_options=options, normalize_reward={"d": True}).run()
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
    """Train ``case``'s descender and measure it (run in a worker process, on one torch thread as training)."""
    import torch

    torch.set_num_threads(1)
    steps, options, seed = CASES[case]
    return share_of_episodes_leaving(trained_descender(steps, options, seed), options)


def shared_jobs(items, folders) -> list[tuple[str, Callable, tuple]]:
    """The selected cases' trainings, computed once for the tests that share them (tests/conftest.py)."""
    cases = [
        item.callspec.params["case"]
        for item in selected(items, test_a_fresh_descender_does_not_learn_to_leave_the_arena)
    ]
    return [(f"learning: {case}", share_leaving_after_training, (case,)) for case in cases]


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.slow(30)
def test_a_fresh_descender_does_not_learn_to_leave_the_arena(case, shared):
    """Default game, seed 1, after 40,960 steps (20 updates): (almost) never out. Measured: seed 1 out in 0% of
    these games at every update from 40,960 to 61,440 steps; seed 0 in 5-35% from 24,576 to 47,104 steps and 0-5%
    from 49,152 to 57,344; seed 2 in 0-30% from 24,576 to 61,440. Seed 1 is the test's because its trajectory is
    settled soonest (the cheapest tripwire), but not before: out in 20-55% of games at every update from 6,144 to
    18,432 steps, then 0-40% to 38,912 with one 80% at 34,816 (2026-12-22). None of the three comes near the
    literal reward's share for long.
    Seed 004's literal reward at 100 Hz, seed 0: by 10,240 steps (5 updates) it has learned to fly out (the
    cause); measured: out in 20% of games at 6,144 steps, 90% at 8,192, 100% at 10,240 and 12,288, and 95-100% at
    every update to 18,432."""
    share = shared.result(f"learning: {case}")
    if case == "paper reward at 100 Hz":
        assert share >= 0.9, share
    else:
        assert share <= 0.1, share
