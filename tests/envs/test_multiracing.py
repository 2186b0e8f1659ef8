import math

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from envs import multiracing_v0
from envs.multiracing import multiracing as mr
from envs.multiracing.heuristic import HeuristicDriver

GAS = np.array([0.0, 1.0, 0.0], np.float32)


def random_actions(env, rng):
    return {a: rng.uniform([-1, 0, 0], [1, 1, 1]).astype(np.float32) for a in env.agents}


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
    box = env.action_space("car_2")
    np.testing.assert_array_equal(box.low, [-1, 0, 0])
    np.testing.assert_array_equal(box.high, [1, 1, 1])
    pix = multiracing_v0.parallel_env(obs_type="pixels").observation_space("car_0")
    assert pix.shape == (64, 64, 3) and pix.dtype == np.uint8


@pytest.mark.parametrize("kwargs, match", [({"num_cars": 5}, "num_cars"), ({"num_cars": 0}, "num_cars"),
                                           ({"obs_type": "rgb"}, "obs_type"), ({"laps": 2}, "laps")])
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


def test_heuristic_completes_laps_random_does_not():
    from envs.controllers import RandomController

    laps = sum(drive_alone(seed)[1]["finished"] for seed in range(20))
    assert laps >= 18  # at least 90%
    env = multiracing_v0.parallel_env(num_cars=1)
    rand = RandomController(env.observation_space("car_0"), env.action_space("car_0"), np.random.default_rng(0))
    assert sum(drive_alone(seed, rand)[1]["finished"] for seed in range(5)) == 0


def test_second_car_gets_half_per_tile():
    env = multiracing_v0.parallel_env(num_cars=2)
    env.reset(seed=5, options={"grid": [0, 1]})
    per_tile = 1000.0 / env.num_tiles
    earned = {a: [] for a in env.agents}
    for _ in range(400):
        _, _, _, _, info = env.step({a: GAS if a == "car_0" else np.array([0, 0, 1], np.float32) for a in env.agents})
        for a in earned:
            if info[a]["reward_tiles"]:
                earned[a].append(info[a]["reward_tiles"])
        if not env.agents:
            break
    env.reset(seed=5, options={"grid": [0, 1]})
    # car_0 drives ahead; afterwards car_1 follows the same tiles
    first = {}
    for t in range(300):
        acts = {"car_0": np.array([0, 1.0, 0], np.float32), "car_1": np.array([0, 0.0, 1.0], np.float32) if t < 60 else GAS}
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
    _, r, term, trunc, info = env.step({a: np.zeros(3, np.float32) for a in env.agents})
    assert info["car_0"]["reward_out"] == -100.0 and info["car_1"]["reward_out"] == 0.0
    assert r["car_0"] <= -100.0
    assert all(term.values()) and not env.agents


def test_backwards_on_road_is_penalised_in_proportion():
    env = multiracing_v0.parallel_env(num_cars=1)
    env.reset(seed=0)
    env.cars[0].angle += math.pi  # face against the road
    _, _, _, _, info = env.step({"car_0": np.zeros(3, np.float32)})
    err = abs(env.heading_error[0])
    assert info["car_0"]["reward_backwards"] == pytest.approx(-mr.BACKWARDS_PENALTY * (err - math.pi / 2))
    env.reset(seed=0)
    _, _, _, _, info = env.step({"car_0": np.zeros(3, np.float32)})
    assert info["car_0"]["reward_backwards"] == 0.0


def test_truncates_after_1000_steps():
    env = multiracing_v0.parallel_env(num_cars=1)
    env.reset(seed=0)
    n = 0
    while env.agents:
        _, _, term, trunc, _ = env.step({"car_0": np.array([0, 0, 1], np.float32)})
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
        env.step({a: np.zeros(3, np.float32) for a in env.agents})
    gap = float(np.dot(np.subtract(env.cars[1].position, env.cars[0].position), side))
    assert gap > mr.CAR_WIDTH * 0.8  # pushed apart by the contact (from 0.6 car widths)


@pytest.mark.parametrize(
    "action, match",
    [
        (np.array([np.nan, 0, 0], np.float32), "NaN"),
        (np.array([0, 2.0, 0], np.float32), "outside"),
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
    obs, *_ = env.step({"car_0": np.zeros(3, np.float32)})
    assert (obs["car_0"][-8:, -10:, 2] > 200).sum() > (corner[..., 2] > 200).sum()


def test_supersuit_wrappers_on_pixels():
    import supersuit as ss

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
