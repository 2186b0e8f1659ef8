import math

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from envs import multilander_v0
from envs.multilander import multilander as ml
from tests.envs.lander_games import team

AGENTS = ml.AGENTS


def random_actions(rng, fire=True):
    return {a: int(rng.integers(5 if (fire and a.endswith("attacker")) else 4)) for a in AGENTS}


def rollout(env, seed, steps, rng_seed=0):
    rng = np.random.default_rng(rng_seed)
    obs, _ = env.reset(seed=seed)
    trace = [obs]
    for _ in range(steps):
        if not env.agents:
            break
        obs, rewards, *_ = env.step(random_actions(rng))
        trace.append(obs | {"rewards": rewards})
    return trace


@pytest.mark.parametrize("reward", ["net", "team", "own"])
def test_pettingzoo_api(reward):
    parallel_api_test(multilander_v0.parallel_env(reward=reward), num_cycles=600)


def test_pettingzoo_seed():
    parallel_seed_test(lambda: multilander_v0.parallel_env(), num_cycles=300)


def test_spaces_are_cached_objects():
    env = multilander_v0.parallel_env()
    for a in AGENTS:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
        assert env.observation_space(a).shape == (32,)
    assert env.action_space("red_descender").n == 4
    assert env.action_space("blue_attacker").n == 5


def test_pettingzoo_api_with_a_view_radius():
    parallel_api_test(multilander_v0.parallel_env(view_radius=8.0), num_cycles=200)


@pytest.mark.parametrize("radius", [4.0, 12.0])
def test_opponents_beyond_the_view_radius_are_hidden_and_flagged(radius):
    full, partial = multilander_v0.parallel_env(), multilander_v0.parallel_env(view_radius=radius)
    assert partial.observation_space("red_attacker").shape == (34,)
    rng, hidden, shown = np.random.default_rng(3), 0, 0
    drivers = team("heuristic", full, "red", rng) | team("heuristic", full, "blue", rng)  # they meet at the pad
    for seed in range(2):
        seen_all, _ = full.reset(seed=seed)
        seen_some, _ = partial.reset(seed=seed)
        while full.agents:
            world = full.unwrapped.lander_states[:, :2] * (ml.X_SCALE, ml.Y_SCALE)
            for i, agent in enumerate(AGENTS):
                obs = seen_some[agent]
                assert partial.observation_space(agent).contains(obs)
                np.testing.assert_array_equal(obs[: 2 * ml.BLOCK], seen_all[agent][: 2 * ml.BLOCK])  # teammates
                for k, j in enumerate((2, 3) if i < 2 else (0, 1)):
                    block = slice((2 + k) * ml.BLOCK, (3 + k) * ml.BLOCK)
                    near = np.hypot(*(world[i] - world[j])) <= radius
                    assert obs[2 * ml.BLOCK * 2 + k] == float(near)
                    expected = seen_all[agent][block] if near else np.zeros(ml.BLOCK, np.float32)
                    np.testing.assert_array_equal(obs[block], expected)
                    hidden, shown = hidden + (not near), shown + near
            actions = {a: int(drivers[a].predict(seen_all[a])[0]) for a in AGENTS}
            seen_all, *_ = full.step(actions)
            seen_some, *_ = partial.step(actions)
    assert hidden > 0 and shown > 0  # both branches met (the teams spawn about 30 m apart)


@pytest.mark.parametrize("frame_skip, steps", [(4, 125), (1, 500), (3, 166)])
def test_episode_truncates_after_5_seconds(frame_skip, steps):
    env = multilander_v0.parallel_env(frame_skip=frame_skip)
    env.reset(seed=1)
    n = 0
    while env.agents:
        _, _, term, trunc, _ = env.step(dict.fromkeys(AGENTS, 0))
        n += 1
        assert not any(term.values())
    assert n == steps and env.physics_steps == steps * frame_skip
    assert all(trunc.values())
    assert ml.MAX_CYCLES == 125 and env.metadata["render_fps"] == ml.FPS / frame_skip


def test_same_seed_same_actions_bit_identical():
    a = rollout(multilander_v0.parallel_env(), seed=7, steps=500)
    b = rollout(multilander_v0.parallel_env(), seed=7, steps=500)
    assert len(a) == len(b) == ml.MAX_CYCLES + 1
    for x, y in zip(a, b):
        for agent in AGENTS:
            assert x[agent].tobytes() == y[agent].tobytes()
        assert x.get("rewards") == y.get("rewards")


def test_different_seeds_give_different_terrain():
    env = multilander_v0.parallel_env()
    env.reset(seed=0)
    t0 = list(env.terrain)
    env.reset(seed=1)
    assert env.terrain != t0


def test_terrain_is_mirror_symmetric_with_flat_pad():
    env = multilander_v0.parallel_env()
    env.reset(seed=3)
    pts = env.terrain
    for (xa, ya), (xb, yb) in zip(pts, reversed(pts)):
        assert xa == -xb and ya == yb
    pad = [y for x, y in pts if abs(x) <= ml.HELIPAD_HALF_W]
    assert pad and all(y == ml.HELIPAD_Y for y in pad)


def test_teams_spawn_in_opposite_top_corners_each_colour_on_either_side():
    env = multilander_v0.parallel_env()
    sides = []
    for seed in range(200):
        env.reset(seed=seed)
        red_sign = 1.0 if env.red_right else -1.0
        for i, hull in enumerate(env.hulls):
            x, y = hull.position
            assert x * (red_sign if i < 2 else -red_sign) > 10
            assert y > ml.ARENA_H - 4
        sides.append(env.red_right)
    assert 80 <= sum(sides) <= 120  # drawn per episode: neither colour keeps a side


def test_observations_stay_in_box_under_random_play_and_fights():
    """Random play with shots, then heuristic attackers ramming descenders: never NaN, always inside."""
    from envs.registry import get_env

    env = multilander_v0.parallel_env()
    space = env.observation_space("red_descender")
    for seed in range(6):
        for obs in rollout(env, seed=seed, steps=500, rng_seed=seed):
            for a in AGENTS:
                assert obs[a].dtype == np.float32 and np.all(np.isfinite(obs[a]))
                assert space.contains(obs[a]), (seed, a, obs[a])
    entry = get_env("lander")
    rng = np.random.default_rng(0)
    ctrl = {
        a: entry.scripted["heuristic" if a.startswith("red") else "random"](a, space, env.action_space(a), rng)
        for a in AGENTS
    }
    hits = 0
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        while env.agents:
            obs, *_ = env.step({a: ctrl[a].predict(obs[a])[0] for a in AGENTS})
            hits += len(env.projectiles)
            for a in AGENTS:
                assert space.contains(obs[a])
    assert hits > 0  # projectiles were in flight


def team_rewards(info, shape):
    """R_T per team from the agents' infos: the descender's own reward plus the attacker's crash and bounds
    terms ("task"), or the sum of the team's own rewards ("paper")."""

    def share(a):
        i = info[a]
        if shape == "paper" or a.endswith("descender"):
            return i["reward_own"]
        return i["reward_crash"] + i["reward_bounds"]

    return {t: share(f"{t}_descender") + share(f"{t}_attacker") for t in ("red", "blue")}


@pytest.mark.parametrize("shape", ml.REWARD_SHAPES)
def test_zero_sum_every_step(shape):
    env = multilander_v0.parallel_env(reward="net", reward_shape=shape)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    while env.agents:
        _, r, _, _, info = env.step(random_actions(rng))
        assert r["red_descender"] + r["blue_descender"] == 0.0
        assert r["red_attacker"] == r["red_descender"] and r["blue_attacker"] == r["blue_descender"]
        team = team_rewards(info, shape)
        assert r["red_descender"] == pytest.approx(team["red"] - team["blue"])


@pytest.mark.parametrize("shape", ml.REWARD_SHAPES)
def test_reward_modes_and_components(shape):
    rng = np.random.default_rng(1)
    envs = {m: multilander_v0.parallel_env(reward=m, reward_shape=shape) for m in ("net", "team", "own")}
    for e in envs.values():
        e.reset(seed=4)
    for _ in range(100):
        actions = random_actions(rng)
        out = {m: e.step(actions) for m, e in envs.items()}
        info = out["net"][4]
        own = {a: info[a]["reward_own"] for a in AGENTS}
        team = team_rewards(info, shape)
        for a in AGENTS:
            i = info[a]
            assert set(i) == set(ml.INFO_KEYS)
            assert i["reward_own"] == pytest.approx(sum(v for k, v in i.items() if k != "reward_own"))
            mine, theirs = ("red", "blue") if a.startswith("red") else ("blue", "red")
            assert out["own"][1][a] == pytest.approx(own[a])
            assert out["team"][1][a] == pytest.approx(team[mine])
            assert out["net"][1][a] == pytest.approx(team[mine] - team[theirs])
            if a.endswith("attacker"):
                assert i["reward_distance"] == i["reward_speed"] == i["reward_legs"] == i["reward_hold"] == 0.0
                opponent = AGENTS[(AGENTS.index(a) + 1) % 4]
                assert i["reward_disruption"] == (-own[opponent] if shape == "task" else 0.0)
            else:
                assert i["reward_approach"] == i["reward_disruption"] == 0.0


def test_paper_descender_reward_formula_on_state():
    env = multilander_v0.parallel_env(reward="own", reward_shape="paper", frame_skip=1)
    env.reset(seed=0)
    _, r, _, _, info = env.step(dict.fromkeys(AGENTS, 0))
    x, y, vx, vy, _, _, cl, cr = env.lander_states[0]
    expected = -10 * math.hypot(x, y) - 15 * math.hypot(vx, vy) + 0.5 * cl + 0.5 * cr
    assert r["red_descender"] == pytest.approx(expected)


def task_potential(block):
    x, y, vx, vy, angle, _, cl, cr = np.clip(block, ml.OBS_LOW, ml.OBS_HIGH)
    out = abs(x) > ml.X_BOUND or y > ml.Y_BOUND
    return (
        -ml.DISTANCE_WEIGHT * math.hypot(x, y)
        - ml.SPEED_WEIGHT * math.hypot(vx, vy)
        - ml.ANGLE_WEIGHT * abs(angle)
        + ml.LEG_WEIGHT * (cl + cr)
        - ml.OUT_OF_BOUNDS_COST * out
    )


def test_task_reward_is_the_change_of_potential_plus_events():
    """A descender's episode pays potential(end) - potential(start) + hold bonus + crash penalty, whatever the path."""
    env = multilander_v0.parallel_env(reward="own")
    rng = np.random.default_rng(5)
    for seed in range(3):
        env.reset(seed=seed)
        start = task_potential(env.lander_states[0])
        total = events = 0.0
        while env.agents:
            _, r, _, _, info = env.step(random_actions(rng))
            total += r["red_descender"]
            events += info["red_descender"]["reward_hold"] + info["red_descender"]["reward_crash"]
            assert info["red_descender"]["reward_crash"] in (0.0, -ml.CRASH_PENALTY)
        assert total == pytest.approx(task_potential(env.lander_states[0]) - start + events)


def test_crash_is_paid_once_when_the_hull_hits_the_ground():
    env = multilander_v0.parallel_env(reward="own")
    env.reset(seed=0)
    crashes = 0.0
    while env.agents:  # noop falls 16 m: it crashes
        _, _, _, _, info = env.step(dict.fromkeys(AGENTS, 0))
        crashes += info["red_descender"]["reward_crash"]
    assert env.crashed[0] and crashes == -ml.CRASH_PENALTY


@pytest.mark.parametrize("shape", ml.REWARD_SHAPES)
def test_out_of_bounds_costs_exactly_when_outside(shape):
    """paper: -20 per physics step outside; task: -100 on the step out, +100 on the step back, never a stream."""
    env = multilander_v0.parallel_env(reward="own", reward_shape=shape)
    rng = np.random.default_rng(2)
    seen_out = 0
    for seed in range(4):
        env.reset(seed=seed)
        env.hulls[1].position = (-ml.ARENA_W / 2 - 3.0, 15.0)  # push the red attacker out
        env.hulls[1].velocity = (-5.0, 0.0)
        was_out = [False] * 4
        while env.agents:
            _, r, _, _, info = env.step(random_actions(rng))
            outside = env.out_of_bounds()
            for i, a in enumerate(AGENTS):
                x, y = env.lander_states[i, :2]
                assert outside[i] == (abs(x) > ml.X_BOUND or y > ml.Y_BOUND)
                if shape == "paper":
                    expected = -ml.OUT_OF_BOUNDS_PENALTY * env.frame_skip if outside[i] else 0.0
                    assert info[a]["reward_bounds"] == pytest.approx(expected, abs=ml.OUT_OF_BOUNDS_PENALTY * 3)
                else:
                    expected = ml.OUT_OF_BOUNDS_COST * (was_out[i] - outside[i])
                    assert info[a]["reward_bounds"] == expected
                seen_out += outside[i]
            was_out = outside
    assert seen_out > 25


def test_side_canonical_observation_layout():
    env = multilander_v0.parallel_env()
    obs, _ = env.reset(seed=5)
    red, blue = obs["red_descender"], obs["blue_descender"]
    np.testing.assert_array_equal(red, obs["red_attacker"])
    np.testing.assert_array_equal(blue, obs["blue_attacker"])
    # The team on the right sees the world mirrored; each sees the other's descender third.
    red_sign, blue_sign = (-1.0, 1.0) if env.red_right else (1.0, -1.0)
    s = env.lander_states[2]
    assert blue[0] == pytest.approx(blue_sign * s[0]) and blue[1] == pytest.approx(s[1])
    assert red[16] == pytest.approx(red_sign * s[0])
    assert red[0] < 0 and blue[0] < 0  # both start on the left of their own view


def test_mirror_symmetry_when_blue_mirrors_red():
    """Blue plays red's canonical actions: the game is the mirror image (exact until contacts)."""
    env = multilander_v0.parallel_env()
    for seed in range(3):
        rng = np.random.default_rng(seed)
        obs, _ = env.reset(seed=seed)
        for _ in range(35):  # flight and shots, before the landers reach the ground
            d, a = int(rng.integers(4)), int(rng.integers(5))
            obs, r, *_ = env.step({"red_descender": d, "red_attacker": a, "blue_descender": d, "blue_attacker": a})
            np.testing.assert_allclose(obs["red_descender"], obs["blue_descender"], atol=1e-5)
            assert abs(r["red_descender"]) < 1e-6


def test_the_colours_are_equal_until_controls_diverge():
    """Heuristic teams on both sides: red's and blue's canonical views agree to rounding error for 20 env steps.

    No side bias in the physics, the terrain or the seat views; afterwards bang-bang control amplifies
    the solver's 1e-13 asymmetries (see the draw band).
    """
    from envs.registry import get_env

    entry = get_env("lander")
    env = entry.make()
    rng = np.random.default_rng(0)
    ctrl = {a: entry.scripted["heuristic"](a, env.observation_space(a), env.action_space(a), rng) for a in AGENTS}
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        for _ in range(20):
            obs, r, *_ = env.step({a: ctrl[a].predict(obs[a])[0] for a in AGENTS})
            np.testing.assert_allclose(obs["red_descender"], obs["blue_descender"], atol=1e-9)
            assert abs(r["red_descender"]) < 1e-6


@pytest.mark.parametrize(
    "actions, match",
    [
        ({"red_descender": 4, "red_attacker": 0, "blue_descender": 0, "blue_attacker": 0}, "red_descender"),
        ({"red_descender": 0, "red_attacker": -1, "blue_descender": 0, "blue_attacker": 0}, "red_attacker"),
        ({"red_descender": 0, "red_attacker": 0, "blue_descender": float("nan"), "blue_attacker": 0}, "blue_descender"),
        ({"red_descender": 0, "red_attacker": 0, "blue_descender": 1.5, "blue_attacker": 0}, "blue_descender"),
        ({"red_descender": 0, "red_attacker": 0, "blue_descender": 0}, "blue_attacker"),
        ({"red_descender": 0, "red_attacker": 0, "blue_descender": 0, "blue_attacker": 0, "ghost": 0}, "ghost"),
    ],
)
def test_bad_actions_raise_clear_value_error(actions, match):
    env = multilander_v0.parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(actions)


def test_numpy_actions_accepted():
    env = multilander_v0.parallel_env()
    env.reset(seed=0)
    env.step({a: np.int64(1) for a in AGENTS})
    env.step({a: np.array(2) for a in AGENTS})


@pytest.mark.parametrize(
    "options, match",
    [
        ({"rewards": "net"}, "rewards"),
        ({"reward": "sum"}, "sum"),
        ({"max_cycles": -1}, "max_cycles"),
        ({"reward_shape": "literal"}, "literal"),
        ({"frame_skip": 0}, "frame_skip"),
        ({"frame_skip": 2.0}, "frame_skip"),
        ({"view_radius": 0}, "view_radius"),
        ({"view_radius": -3.0}, "view_radius"),
        ({"view_radius": True}, "view_radius"),
        ({"view_radius": "far"}, "view_radius"),
        ({"view_radius": math.inf}, "view_radius"),
    ],
)
def test_bad_options_raise(options, match):
    with pytest.raises(ValueError, match=match):
        multilander_v0.parallel_env(**options)


def test_rgb_array_render():
    env = multilander_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    env.step({a: 4 if a.endswith("attacker") else 2 for a in AGENTS})
    frame = env.render()
    assert frame.shape == (400, 600, 3) and frame.dtype == np.uint8
    assert frame.std() > 0
    env.close()


def test_attacker_fires_with_cooldown_and_projectiles_expire():
    env = multilander_v0.parallel_env(frame_skip=1)  # cooldown and lifetime count physics steps
    env.reset(seed=0)
    fire = {"red_descender": 0, "red_attacker": 4, "blue_descender": 0, "blue_attacker": 0}
    counts = []
    for _ in range(ml.PROJECTILE_LIFETIME + ml.PROJECTILE_COOLDOWN):
        env.step(fire)
        counts.append(len(env.projectiles))
    assert counts[0] == 1
    assert counts[ml.PROJECTILE_COOLDOWN - 1] == 1 and counts[ml.PROJECTILE_COOLDOWN] == 2
    assert max(counts) == ml.PROJECTILE_LIFETIME // ml.PROJECTILE_COOLDOWN  # old shots vanish


def test_state_is_read_from_the_right_bodies_while_projectiles_fly_and_park():
    env = multilander_v0.parallel_env()
    rng = np.random.default_rng(3)
    env.reset(seed=3)
    for _ in range(3 * ml.PROJECTILE_LIFETIME // env.frame_skip):
        env.step({**random_actions(rng), "red_attacker": 4, "blue_attacker": 4})
        for i, hull in enumerate(env.hulls):
            x, y, vx, vy, angle, omega = env.lander_states[i, :6]
            assert (x * ml.X_SCALE, y * ml.Y_SCALE + ml.PAD_REF_Y) == pytest.approx(tuple(hull.position))
            assert (vx / ml.VX_SCALE, vy / ml.VY_SCALE) == pytest.approx(tuple(hull.velocity))
            assert (math.cos(angle), math.sin(angle)) == pytest.approx((math.cos(hull.angle), math.sin(hull.angle)))
            assert omega / ml.OMEGA_SCALE == pytest.approx(hull.angular_velocity)
    parked = [body for pool in env._projectile_pool.values() for body in pool]
    assert parked  # some shots expired and wait, in the space, colliding with nothing
    for body in parked:
        assert body.space is env.space and body.position.y < -ml.ARENA_H
        assert all(shape.filter.categories == 0 for shape in body.shapes)


def test_human_render_opens_and_closes_a_window():
    env = multilander_v0.parallel_env(render_mode="human")  # SDL's dummy driver in tests (conftest)
    env.reset(seed=0)
    env.step(dict.fromkeys(AGENTS, 0))
    assert env.render() is None
    env.close()
    env.close()  # closing twice is fine


def test_pickled_copies_are_fresh_envs_with_their_own_generator():
    """PettingZoo's way (EzPickle): an unpickled copy is rebuilt from the constructor's options."""
    import pickle

    env = multilander_v0.parallel_env(reward="team", frame_skip=2)
    env.reset(seed=0)
    env.step(dict.fromkeys(AGENTS, 2))
    terrains = set()
    for _ in range(3):
        twin = pickle.loads(pickle.dumps(env))
        assert twin.reward_mode == "team" and twin.frame_skip == 2 and not twin.agents
        twin.reset()  # unseeded: each copy draws from its own generator
        terrains.add(tuple(twin.terrain))
    assert len(terrains) == 3


def test_deep_copies_are_snapshots_that_step_alike():
    import copy

    env = multilander_v0.parallel_env()
    env.reset(seed=3)
    for _ in range(20):
        env.step(dict.fromkeys(AGENTS, 2))
    twin = copy.deepcopy(env)
    actions = {**dict.fromkeys(AGENTS, 2), "red_attacker": 4}
    for _ in range(10):  # pymunk's copy drops the joints' warm-start impulses: equal to rounding, not bits
        a, b = env.step(actions), twin.step(actions)
        for agent in AGENTS:
            np.testing.assert_allclose(a[0][agent], b[0][agent], atol=1e-9)
    assert twin.space is not env.space and twin.np_random is not env.np_random
    assert twin.np_random.integers(2**31) == env.np_random.integers(2**31)


def test_pettingzoo_sb3_tutorial_pipeline_runs_and_copies_draw_different_terrains():
    import supersuit as ss

    env = ss.pad_action_space_v0(multilander_v0.parallel_env())  # SuperSuit's answer to Discrete(4) beside Discrete(5)
    env.reset(seed=42)
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=0, base_class="stable_baselines3")
    obs = vec.reset()
    assert obs.shape == (2 * len(AGENTS), 32)
    for _ in range(3):
        vec.step(np.zeros(2 * len(AGENTS), dtype=int))
    games = [venv.par_env.unwrapped for venv in vec.venv.vec_envs]
    assert games[0].terrain != games[1].terrain
    vec.close()


def test_envs_are_garbage_collected():
    import gc
    import weakref

    refs = []
    for _ in range(50):
        env = multilander_v0.parallel_env()
        env.observation_space("red_descender"), env.action_space("red_attacker")
        env.reset(seed=0)
        refs.append(weakref.ref(env))
    del env
    gc.collect()
    assert sum(r() is not None for r in refs) == 0


def test_places_come_from_the_net_reward_only():
    net = multilander_v0.parallel_env()
    band = net.unwrapped.draw_band
    assert [ml.result(net, [r, -r], [{}, {}])["places"] for r in (band + 1, 0.0, -band - 1)] == [[1, 2], [1, 1], [2, 1]]
    with pytest.raises(ValueError, match="places come from the net reward; this game's reward is 'own'"):
        ml.result(multilander_v0.parallel_env(reward="own"), [100.0, -100.0], [{}, {}])
