"""What PPO learns through the engine on the lander: a fresh descender does not learn to leave the arena.

Slow-ish (trainings of 50k and 25k env steps); the learning benchmarks (benchmarks/learning.py) hold the
longer proof over seeds.
"""

import pytest
from stable_baselines3.common.logger import configure

from envs import multilander_v0
from envs.multilander import multilander as ml
from selfplay.config import PPOConfig
from selfplay.engine import Engine
from selfplay.paradigms import seat_alone
from selfplay.policies import make_model

SEAT = "red_descender"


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


@pytest.mark.parametrize(
    "steps, options, most", [(50_000, {}, 0.1), (25_000, {"reward_shape": "paper", "frame_skip": 1}, None)]
)
def test_a_fresh_descender_does_not_learn_to_leave_the_arena(steps, options, most):
    """Default game after 50k steps: (almost) never out (seed 0 left in 45% of games at 25k, 0% at 50k).
    Seed 004's literal reward at 100 Hz: by 25k it has learned to fly out (the cause)."""
    share = share_of_episodes_leaving(trained_descender(steps, options), options)
    if most is None:
        assert share >= 0.9, share
    else:
        assert share <= most, share
