import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from envs import multilander_v0
from envs.controllers import NoopController, RandomController
from envs.seat_env import SeatEnv


def noop_others(seat: str):
    env = multilander_v0.parallel_env()
    return {a: NoopController(env.observation_space(a), env.action_space(a)) for a in env.possible_agents if a != seat}


def make_seat(seat="red_attacker"):
    return SeatEnv(multilander_v0.parallel_env, seat, noop_others(seat))


@pytest.mark.parametrize("seat", ["red_descender", "blue_attacker"])
def test_env_checkers_pass_without_warnings(seat):
    env = make_seat(seat)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)
        sb3_check_env(env)


def test_spaces_are_the_seats_own():
    assert make_seat("red_descender").action_space.n == 4
    assert make_seat("red_attacker").action_space.n == 5
    assert make_seat("red_attacker").observation_space.shape == (32,)


def test_ppo_trains_a_seat_under_dummy_and_subproc_vec_envs():
    for vec_cls in (DummyVecEnv, SubprocVecEnv):
        vec = vec_cls([make_seat, make_seat])
        model = PPO("MlpPolicy", vec, n_steps=32, batch_size=32, n_epochs=1, policy_kwargs={"net_arch": [16]}, seed=0)
        model.learn(total_timesteps=64)
        assert model.num_timesteps >= 64
        vec.close()


def test_other_seats_follow_their_controllers_and_reset_is_seeded():
    env = multilander_v0.parallel_env()
    rng = np.random.default_rng(0)
    ctrl = {a: RandomController(env.observation_space(a), env.action_space(a), rng) for a in env.possible_agents}
    seat = SeatEnv(
        multilander_v0.parallel_env, "red_descender", {a: c for a, c in ctrl.items() if a != "red_descender"}
    )
    a, _ = seat.reset(seed=3)
    b, _ = seat.reset(seed=3)
    np.testing.assert_array_equal(a, b)
    obs, reward, term, trunc, info = seat.step(0)
    assert obs.shape == (32,) and isinstance(reward, float) and "reward_own" in info


def test_bad_seat_or_missing_controller():
    with pytest.raises(ValueError, match="unknown seat"):
        SeatEnv(multilander_v0.parallel_env, "green_descender", {})
    with pytest.raises(ValueError, match="no controller"):
        SeatEnv(multilander_v0.parallel_env, "red_descender", {})
