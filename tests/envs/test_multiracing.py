import copy
import gc
import math
import pickle
import warnings
import weakref
from collections.abc import Callable

import cloudpickle
import numpy as np
import pytest
import supersuit as ss
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from envs import multiracing_v0
from envs.controllers import NoopController, RandomController
from envs.multiracing import multiracing as mr
from envs.multiracing.heuristic import HeuristicDriver
from envs.registry import get_env
from envs.seat_env import SeatEnv
from tests.conftest import selected

GAS = mr.action_for(0.0, 1.0, 0.0)  # full gas, wheels straight
BRAKE = mr.action_for(0.0, 0.0, 1.0)  # full brake, no gas
NOOP = np.array(mr.NOOP_ACTION, np.float32)


def random_actions(env, rng):
    return {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents}


@pytest.mark.parametrize("num_cars", [1, 2, 4])
@pytest.mark.parametrize("obs_type", ["vector", "pixels"])
def test_pettingzoo_api_and_seed(num_cars, obs_type):
    cycles = 1000 if obs_type == "vector" else 150
    parallel_api_test(multiracing_v0.parallel_env(num_cars=num_cars, obs_type=obs_type), num_cycles=cycles)
    parallel_seed_test(lambda: multiracing_v0.parallel_env(num_cars=num_cars, obs_type=obs_type), num_cycles=100)


def test_spaces():
    env = multiracing_v0.parallel_env(num_cars=3)
    assert env.observation_space("car_0").shape == (mr.VECTOR_BASE + 8,)
    assert env.observation_space("car_1") is env.observation_space("car_1")
    assert env.action_space("car_2") is env.action_space("car_2")
    box = env.action_space("car_2")
    np.testing.assert_array_equal(box.low, [-1, -1, -1])
    np.testing.assert_array_equal(box.high, [1, 1, 1])
    assert box.dtype == np.float32 and box.contains(NOOP) and box.contains(GAS) and box.contains(BRAKE)
    pix = multiracing_v0.parallel_env(obs_type="pixels").observation_space("car_0")
    assert pix.shape == (64, 64, 3) and pix.dtype == np.uint8


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"num_cars": 5}, "num_cars"),
        ({"num_cars": 0}, "num_cars"),
        ({"obs_type": "rgb"}, "obs_type"),
        ({"laps": 2}, "laps"),
    ],
)
def test_bad_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        multiracing_v0.parallel_env(**kwargs)


def test_same_seed_same_actions_identical_and_in_space():
    def roll():
        env = multiracing_v0.parallel_env(num_cars=2)
        rng = np.random.default_rng(0)
        obs, _ = env.reset(seed=11)
        out = [obs]
        while env.agents:
            obs, *_ = env.step(random_actions(env, rng))
            out.append(obs)
            for a, o in obs.items():
                assert env.observation_space(a).contains(o), (a, o)
        return out

    a, b = roll(), roll()
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for k in x:
            assert x[k].tobytes() == y[k].tobytes()


def test_new_track_each_episode_and_closed_loop():
    env = multiracing_v0.parallel_env()
    env.reset(seed=0)
    t0 = env.track.copy()
    env.reset(seed=1)
    assert t0.shape != env.track.shape or not np.allclose(t0, env.track)
    step = np.linalg.norm(np.roll(env.track, -1, axis=0) - env.track, axis=1)
    assert step.max() < 1.5 * mr.TILE_LENGTH  # the last tile joins the first


def test_grid_slots_seeded_and_fixable():
    env = multiracing_v0.parallel_env(num_cars=2)
    slots = {tuple(env.reset(seed=s)[1]["car_0"]["grid_slot"] for _ in [0]) for s in range(20)}
    assert len(slots) == 2  # over seeds, car_0 starts in both slots
    _, info = env.reset(seed=0, options={"grid": [1, 0]})
    assert info["car_0"]["grid_slot"] == 1 and info["car_1"]["grid_slot"] == 0
    with pytest.raises(ValueError, match="grid"):
        env.reset(seed=0, options={"grid": [0, 0]})


def drive_alone(seed, driver=None):
    env = multiracing_v0.parallel_env(num_cars=1)
    driver = driver or HeuristicDriver(env.observation_space("car_0"), env.action_space("car_0"))
    obs, _ = env.reset(seed=seed)
    total, tiles, steps = 0.0, 0.0, 0
    while env.agents:
        obs, r, term, trunc, info = env.step({"car_0": driver.predict(obs["car_0"])[0]})
        total += r["car_0"]
        tiles += info["car_0"]["reward_tiles"]
        steps += 1
    return env, info["car_0"], total, tiles, steps


def test_full_lap_alone_earns_1000_minus_time():
    env, info, total, tiles, steps = drive_alone(seed=3)
    assert info["finished"] and info["progress"] == 1.0 and info["finish_step"] == steps
    assert tiles == pytest.approx(1000.0, abs=1000.0 / env.num_tiles)
    assert total == pytest.approx(1000.0 - 0.1 * steps, abs=1000.0 / env.num_tiles + 1e-6)


def laps_alone() -> tuple[int, int]:
    """Laps the heuristic completes alone on 20 seeds, and random driving on 5."""
    laps = sum(drive_alone(seed)[1]["finished"] for seed in range(20))
    env = multiracing_v0.parallel_env(num_cars=1)
    rand = RandomController(env.observation_space("car_0"), env.action_space("car_0"), np.random.default_rng(0))
    return laps, sum(drive_alone(seed, rand)[1]["finished"] for seed in range(5))


def test_heuristic_completes_laps_random_does_not(shared):
    laps, random_laps = shared.result("racing laps alone")
    assert laps >= 18  # at least 90%
    assert random_laps == 0


def test_second_car_gets_half_per_tile():
    env = multiracing_v0.parallel_env(num_cars=2)
    env.reset(seed=5, options={"grid": [0, 1]})
    per_tile = 1000.0 / env.num_tiles
    earned = {a: [] for a in env.agents}
    for _ in range(400):
        _, _, _, _, info = env.step({a: GAS if a == "car_0" else BRAKE for a in env.agents})
        for a in earned:
            if info[a]["reward_tiles"]:
                earned[a].append(info[a]["reward_tiles"])
        if not env.agents:
            break
    env.reset(seed=5, options={"grid": [0, 1]})
    # car_0 drives ahead; afterwards car_1 follows the same tiles
    first = {}
    for t in range(300):
        acts = {"car_0": GAS, "car_1": BRAKE if t < 60 else GAS}
        _, _, _, _, info = env.step(acts)
        for a in env.possible_agents:
            if a in info and info[a]["reward_tiles"]:
                first.setdefault(a, []).append(info[a]["reward_tiles"])
        if not env.agents:
            break
    assert earned["car_0"] and all(v == pytest.approx(per_tile) for v in earned["car_0"])
    assert any(v == pytest.approx(per_tile / 2) for v in first.get("car_1", []))


def test_leaving_the_playfield_ends_with_minus_100():
    env = multiracing_v0.parallel_env(num_cars=2)
    env.reset(seed=0)
    env.cars[0].position = (mr.PLAYFIELD + 1.0, 0.0)
    _, r, term, trunc, info = env.step({a: NOOP for a in env.agents})
    assert info["car_0"]["reward_out"] == -100.0 and info["car_1"]["reward_out"] == 0.0
    assert r["car_0"] <= -100.0
    assert all(term.values()) and not env.agents


def test_backwards_on_road_is_penalised_in_proportion():
    env = multiracing_v0.parallel_env(num_cars=1)
    env.reset(seed=0)
    env.cars[0].angle += math.pi  # face against the road
    _, _, _, _, info = env.step({"car_0": NOOP})
    err = abs(env.heading_error[0])
    assert info["car_0"]["reward_backwards"] == pytest.approx(-mr.BACKWARDS_PENALTY * (err - math.pi / 2))
    env.reset(seed=0)
    _, _, _, _, info = env.step({"car_0": NOOP})
    assert info["car_0"]["reward_backwards"] == 0.0


def test_truncates_after_1000_steps():
    env = multiracing_v0.parallel_env(num_cars=1)
    env.reset(seed=0)
    n = 0
    while env.agents:
        _, _, term, trunc, _ = env.step({"car_0": BRAKE})
        n += 1
    assert n == 1000 and all(trunc.values()) and not any(term.values())


def test_cars_collide_physically():
    env = multiracing_v0.parallel_env(num_cars=2)
    env.reset(seed=0)
    env.cars[1].angle = env.cars[0].angle
    start = np.array(env.cars[0].position)
    side = np.array([-math.sin(env.cars[0].angle), math.cos(env.cars[0].angle)])
    env.cars[1].position = tuple(start + side * mr.CAR_WIDTH * 0.6)  # overlapping, side by side
    for _ in range(10):
        env.step({a: NOOP for a in env.agents})
    gap = float(np.dot(np.subtract(env.cars[1].position, env.cars[0].position), side))
    assert gap > mr.CAR_WIDTH * 0.8  # pushed apart by the contact (from 0.6 car widths)


@pytest.mark.parametrize(
    "action, match",
    [
        (np.array([np.nan, 0, 0], np.float32), "NaN"),
        (np.array([0, 2.0, 0], np.float32), "outside"),
        (np.array([0, 0, -1.5], np.float32), "outside"),
        (np.array([0, np.inf, 0], np.float32), "NaN or inf"),
        (np.array([0, 1.0], np.float32), "shape"),
        ("fast", "not numeric"),
    ],
)
def test_bad_actions(action, match):
    env = multiracing_v0.parallel_env(num_cars=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step({"car_0": action, "car_1": np.zeros(3, np.float32)})
    with pytest.raises(ValueError, match="car_1"):
        env.step({"car_0": np.zeros(3, np.float32)})


def test_pixel_view_colours_and_render():
    env = multiracing_v0.parallel_env(num_cars=2, obs_type="pixels", render_mode="rgb_array")
    obs, _ = env.reset(seed=0, options={"grid": [0, 1]})
    ego = obs["car_0"]
    red = (ego[..., 0] > 150) & (ego[..., 1] < 50) & (ego[..., 2] < 50)
    blue = (ego[..., 2] > 200) & (ego[..., 0] < 50) & (ego[..., 1] < 50)
    assert red[: 64 - 8].sum() > 10  # the ego car is red...
    assert blue[: 64 - 8].sum() > 10  # ...and the car beside it blue
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8


def test_pixel_backwards_triangle():
    env = multiracing_v0.parallel_env(num_cars=1, obs_type="pixels")
    obs, _ = env.reset(seed=0)
    corner = obs["car_0"][-8:, -10:]
    env.cars[0].angle += math.pi
    obs, *_ = env.step({"car_0": NOOP})
    assert (obs["car_0"][-8:, -10:, 2] > 200).sum() > (corner[..., 2] > 200).sum()


def test_supersuit_wrappers_on_pixels():
    env = multiracing_v0.parallel_env(num_cars=2, obs_type="pixels")
    env = ss.color_reduction_v0(env, mode="full")
    env = ss.resize_v1(env, x_size=32, y_size=32)
    env = ss.frame_stack_v1(env, 3)
    obs, _ = env.reset(seed=0)
    assert obs["car_0"].shape == (32, 32, 3)
    obs, *_ = env.step({a: np.zeros(3, np.float32) for a in env.agents})
    assert env.observation_space("car_0").contains(obs["car_0"])


def test_human_render_opens_and_closes_a_window():
    env = multiracing_v0.parallel_env(num_cars=2, render_mode="human")  # SDL's dummy driver in tests (conftest)
    env.reset(seed=0)
    env.step({a: np.zeros(3, np.float32) for a in env.agents})
    env.close()
    env.close()


# --- the symmetric action layout -----------------------------------------------------


def test_action_mapping_to_controls():
    assert mr.controls([0, 0, 0]) == (0.0, mr.GAS_AT_ZERO, 0.0)  # the zero action drives, brake off
    assert mr.controls(mr.NOOP_ACTION) == (0.0, 0.0, 0.0)
    assert mr.controls([1, 1, 1]) == (1.0, 1.0, 1.0) and mr.controls([-1, -1, -1]) == (-1.0, 0.0, 0.0)
    assert mr.controls([0, 0, mr.BRAKE_FROM])[2] == 0.0 and mr.controls([0, 0, 0.75])[2] == pytest.approx(0.5)
    grid = np.linspace(-1, 1, 41)
    gas = [mr.controls([0, a, 0])[1] for a in grid]
    assert np.all(np.diff(gas) > 0) and gas[0] == 0.0 and gas[-1] == 1.0
    for steer, g, b in [(0.3, 0.0, 0.0), (-1.0, 0.25, 0.0), (1.0, 0.8, 0.4), (0.0, 1.0, 1.0)]:
        action = mr.action_for(steer, g, b)
        assert mr.controls(action) == pytest.approx((steer, g, b), abs=1e-6)
        assert multiracing_v0.parallel_env().action_space("car_0").contains(action)
    with pytest.raises(ValueError, match="controls out of range"):
        mr.action_for(0.0, 1.5, 0.0)


def drive_straight(action, steps, env=None):
    """(displacement along the start heading in m, final forward speed in m/s, every step's forward speed)."""
    env = env or multiracing_v0.parallel_env(num_cars=1)
    env.reset(seed=0)
    start, heading = np.array(env.cars[0].position), np.array([math.cos(env.angle[0]), math.sin(env.angle[0])])
    speeds = []
    for _ in range(steps):
        obs, *_ = env.step({"car_0": np.asarray(action, np.float32)})
        speeds.append(float(obs["car_0"][len(mr.RAY_ANGLES)]) * mr.SPEED_SCALE)
    return float(np.dot(np.array(env.cars[0].position) - start, heading)), speeds[-1], speeds


def test_zero_action_drives_noop_stands_still_brake_never_reverses():
    ahead, speed, _ = drive_straight(np.zeros(3), 100)
    assert ahead > 5.0 and speed > 5.0  # 2 s at half gas
    ahead, speed, _ = drive_straight(NOOP, 100)
    assert abs(ahead) < 1e-6 and speed == 0.0
    env = multiracing_v0.parallel_env(num_cars=1)
    drive_straight(GAS, 50, env)
    speeds = []
    for _ in range(150):
        obs, *_ = env.step({"car_0": BRAKE})
        speeds.append(float(obs["car_0"][len(mr.RAY_ANGLES)]) * mr.SPEED_SCALE)
    assert min(speeds) > -1e-4 and speeds[-1] == pytest.approx(0.0, abs=1e-4)  # stops, never backs up


def test_positive_steering_turns_left():
    for steer, sign in ((1.0, 1), (-1.0, -1)):
        env = multiracing_v0.parallel_env(num_cars=1)
        env.reset(seed=0)
        start = env.angle[0]
        for _ in range(50):
            env.step({"car_0": mr.action_for(steer, 1.0, 0.0)})
        assert sign * (env.angle[0] - start) > 0.3  # counter-clockwise (left) for positive steering


def scripted_progress(name, seeds):
    entry, progress = get_env("racing"), []
    for seed in seeds:
        env = multiracing_v0.parallel_env(num_cars=1)
        driver = entry.scripted[name](
            "car_0", env.observation_space("car_0"), env.action_space("car_0"), np.random.default_rng(seed)
        )
        obs, _ = env.reset(seed=seed)
        while env.agents:
            obs, _, _, _, info = env.step({"car_0": driver.predict(obs["car_0"])[0]})
        progress.append(info["car_0"]["progress"])
    return float(np.mean(progress))


def progress_of_the_scripted_drivers() -> tuple[float, float, float]:
    """Mean lap progress of noop, random and heuristic driving alone, on 6 seeds."""
    return tuple(scripted_progress(n, range(6)) for n in ("noop", "random", "heuristic"))


def shared_jobs(items, folders) -> list[tuple[str, Callable, tuple]]:
    """The laps driven alone, computed once for the tests that share them (tests/conftest.py): seconds of driving."""
    jobs = [
        ("racing laps alone", laps_alone, test_heuristic_completes_laps_random_does_not),
        (
            "racing scripted progress",
            progress_of_the_scripted_drivers,
            test_registry_noop_does_nothing_random_drives_heuristic_laps,
        ),
    ]
    return [(key, fn, ()) for key, fn, test in jobs if selected(items, test)]


def test_registry_noop_does_nothing_random_drives_heuristic_laps(shared):
    env = multiracing_v0.parallel_env(num_cars=1)
    noop = get_env("racing").scripted["noop"]("car_0", env.observation_space("car_0"), env.action_space("car_0"), None)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(noop.predict(obs["car_0"])[0], NOOP)
    with pytest.raises(ValueError, match="not in the action space"):
        NoopController(env.observation_space("car_0"), env.action_space("car_0"), (0.0, -2.0, 0.0))
    lander, seat = get_env("lander").make(), "red_descender"
    lander_noop = get_env("lander").scripted["noop"](
        seat, lander.observation_space(seat), lander.action_space(seat), None
    )
    assert lander_noop.act(None) == 0  # the lander's noop is still Discrete action 0
    noop_p, random_p, heuristic_p = shared.result("racing scripted progress")
    assert random_p > noop_p + 0.05  # uniform random actions drive (noop only holds its start tiles)
    assert heuristic_p > random_p + 0.5 and heuristic_p == 1.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fresh_ppo_policy_drives_from_step_zero(seed):
    alone = lambda render_mode=None: multiracing_v0.parallel_env(num_cars=1, render_mode=render_mode)  # noqa: E731
    seat = SeatEnv(alone, "car_0", {})
    model = PPO("MlpPolicy", seat, seed=seed, device="cpu")  # SB3's default init: mean action about 0
    obs, _ = seat.reset(seed=seed)
    start = np.array(seat.game.cars[0].position)
    for _ in range(150):
        obs, *_ = seat.step(model.predict(obs, deterministic=True)[0])
    assert np.linalg.norm(np.array(seat.game.cars[0].position) - start) > 10.0  # 3 s; about 16 m at half gas


def test_seat_passes_the_env_checkers_without_warnings():
    game = multiracing_v0.parallel_env(num_cars=2)
    others = {"car_1": NoopController(game.observation_space("car_1"), game.action_space("car_1"), mr.NOOP_ACTION)}
    seat = SeatEnv(multiracing_v0.parallel_env, "car_0", others)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3 warns about asymmetric boxes: the old [0, 1] gas and brake
        check_env(seat, skip_render_check=True)
        sb3_check_env(seat)


# --- copies ----------------------------------------------------------------------------


@pytest.mark.parametrize("obs_type", ["vector", "pixels"])
def test_pickle_after_reset_builds_a_fresh_env_from_the_arguments(obs_type):
    env = multiracing_v0.parallel_env(num_cars=3, obs_type=obs_type, max_cycles=40)
    env.reset(seed=0)
    env.step(random_actions(env, np.random.default_rng(0)))
    for dumps, loads in ((pickle.dumps, pickle.loads), (cloudpickle.dumps, cloudpickle.loads)):
        clone = loads(dumps(env))
        assert clone.agents == [] and (clone.num_cars, clone.obs_type, clone.max_cycles) == (3, obs_type, 40)
        assert clone.np_random is not env.np_random
        obs, _ = clone.reset(seed=0)
        assert clone.observation_space("car_0").contains(obs["car_0"])
        steps = 0
        while clone.agents:
            clone.step(random_actions(clone, np.random.default_rng(1)))
            steps += 1
        assert steps == 40


def test_deepcopy_after_reset_is_an_independent_snapshot():
    env = multiracing_v0.parallel_env(num_cars=2, render_mode="rgb_array")
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(30):
        env.step(random_actions(env, rng))
    snap = copy.deepcopy(env)
    assert snap.cars[0] is not env.cars[0] and snap.space is not env.space
    assert all(car in snap.space.bodies for car in snap.cars)
    for _ in range(60):  # the same actions: the same episode
        acts = random_actions(env, rng)
        a, b = env.step(acts), snap.step(acts)
        for x, y in zip(a, b):
            assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
    np.testing.assert_array_equal(env.render(), snap.render())
    snap.cars[0].position = (0.0, 0.0)  # and nothing is shared
    snap.step({a: NOOP for a in snap.agents})
    assert tuple(env.cars[0].position) != (0.0, 0.0)


def test_supersuit_sb3_pipeline_copies_draw_their_own_tracks():
    """PettingZoo's SB3 tutorial: reset, to a vector env, concatenated copies (pickled), PPO."""
    env = multiracing_v0.parallel_env(num_cars=2, max_cycles=50)
    env.reset(seed=42)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    vec = ss.concat_vec_envs_v1(vec, 2, num_cpus=0, base_class="stable_baselines3")
    copies = [markov.par_env for markov in vec.venv.vec_envs]
    for _ in range(2):  # every reset: each copy its own track
        obs = vec.reset()
        assert obs.shape == (4, mr.VECTOR_BASE + 4)
        assert copies[0].track.shape != copies[1].track.shape or not np.allclose(copies[0].track, copies[1].track)
        for _ in range(5):
            obs, rewards, dones, infos = vec.step(np.zeros((4, 3), np.float32))
        assert obs.shape == (4, mr.VECTOR_BASE + 4) and rewards.shape == (4,)
    # No seed=: SB3 would call ConcatVecEnv.seed, which SuperSuit lacks (the tutorial passes none either).
    model = PPO("MlpPolicy", vec, n_steps=32, batch_size=64, n_epochs=1, policy_kwargs={"net_arch": [16]}, device="cpu")
    model.learn(total_timesteps=128)
    assert model.num_timesteps >= 128
    vec.close()


def test_envs_are_garbage_collected():
    refs = []
    for seed in range(50):
        env = multiracing_v0.parallel_env(num_cars=2)
        env.reset(seed=seed)
        env.observation_space("car_0"), env.action_space("car_1")  # spaces must not pin the env (functools.cache did)
        refs.append(weakref.ref(env))
    del env
    gc.collect()
    assert sum(r() is not None for r in refs) == 0
