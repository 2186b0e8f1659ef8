"""What PPO learns through the engine on the lander: seed 004's literal reward teaches a fresh descender to leave
the arena, fast.

Slow-ish (a training of 10k env steps, half a minute of one core): computed once (tests/conftest.py,
``SharedJobs``) in whichever test process runs it, beside the other tests. The default reward's side of the
contrast, that a descender trained on it does not learn to leave, is a claim over seeds, so it lives in the
learning benchmark (``benchmarks/learning.py --game lander``, its ``left the arena`` column): at the 40,960 env
steps this test once trained on (2026-12-22, seeds 1-3, both seats, 20 held-out games each) the trained
descenders left in 0%, 0%, 0%, 5%, 45% and 50% of games (seed 1's red one in 20-55% at every update from 6,144
to 18,432 steps): none learned to leave as the literal reward's does. Seed 1's red share alone, which this test
asserted, went from 80% at 34,816 steps to 0% at 40,960: a tripwire no harmless change could be trusted to keep.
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
    "paper reward at 100 Hz": (10_240, {"reward_shape": "paper", "frame_skip": 1}, 0),
}
"""Each case's budget in env steps, its game options and its training seed."""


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
        for item in selected(items, test_a_fresh_descender_learns_to_leave_the_arena_under_the_literal_reward)
    ]
    return [(f"learning: {case}", share_leaving_after_training, (case,)) for case in cases]


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.slow(30)
def test_a_fresh_descender_learns_to_leave_the_arena_under_the_literal_reward(case, shared):
    """Seed 004's literal reward at 100 Hz, seed 0: by 10,240 steps (5 updates) it has learned to fly out (the
    cause of the task shape, see MultiLanderEnv's Rewards); measured: out in 20% of games at 6,144 steps, 90% at
    8,192, 100% at 10,240 and 12,288, and 95-100% at every update to 18,432."""
    assert shared.result(f"learning: {case}") >= 0.9
