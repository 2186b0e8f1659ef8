"""The scripted racing driver styles drive differently (envs/multiracing/heuristic.py STYLES)."""

from collections.abc import Callable

import numpy as np
import pytest

from envs.multiracing import multiracing as mr
from envs.registry import get_env
from tests.conftest import selected
from tests.envs.strategy_features import leave_one_out_accuracy

STYLES = ("heuristic", "cautious", "aggressive", "blocker")
SEEDS = range(5)
SPEED, OFFSET = len(mr.RAY_ANGLES), len(mr.RAY_ANGLES) + 4  # indices in the vector observation


def race(style: str, seed: int, rival: str = "heuristic") -> dict[str, float]:
    """Car 0 drives ``style`` from the back of the grid against ``rival``: its pace and its line."""
    entry = get_env("racing")
    env = entry.make(num_cars=2)
    obs, _ = env.reset(seed=seed, options={"grid": [1, 0]})
    rng = np.random.default_rng(seed)
    me, other = env.possible_agents
    drivers = {
        me: entry.scripted[style](me, env.observation_space(me), env.action_space(me), rng),
        other: entry.scripted[rival](other, env.observation_space(other), env.action_space(other), rng),
    }
    speed, offset, steer = [], [], []
    while env.agents:
        actions = {car: np.asarray(drivers[car].predict(obs[car])[0]) for car in env.agents}
        speed.append(obs[me][SPEED] * mr.SPEED_SCALE)
        offset.append(obs[me][OFFSET] * mr.TRACK_WIDTH / 2)
        steer.append(abs(float(actions[me][0])))
        obs, *_ = env.step(actions)
    return {
        "speed": float(np.mean(speed)),
        "top_speed": float(np.percentile(speed, 95)),
        "line_spread": float(np.std(offset)),
        "steering": float(np.mean(steer)),
    }


def drive_every_style() -> dict[str, list[dict[str, float]]]:
    return {style: [race(style, seed) for seed in SEEDS] for style in STYLES}


def shared_jobs(items, folders) -> list[tuple[str, Callable, tuple]]:
    """The styles' races, computed once for the tests that share them (tests/conftest.py): seconds of driving."""
    tests = (test_every_style_is_recognised_from_how_it_drives, test_each_style_has_its_signature)
    return [("racing styles", drive_every_style, ())] if any(selected(items, t) for t in tests) else []


@pytest.fixture(scope="module")
def driven(shared) -> dict[str, list[dict[str, float]]]:
    return shared.result("racing styles")


@pytest.mark.slow(6)  # the first to ask drives the races, early, so the other finds them
def test_every_style_is_recognised_from_how_it_drives(driven):
    features = {style: np.array([list(r.values()) for r in races]) for style, races in driven.items()}
    accuracy, per_style = leave_one_out_accuracy(features)
    assert accuracy >= 0.8 and min(per_style.values()) >= 0.5, per_style  # chance: 0.25


def test_each_style_has_its_signature(driven):
    mean = {style: {k: np.mean([r[k] for r in races]) for k in races[0]} for style, races in driven.items()}
    assert mean["cautious"]["top_speed"] < mean["heuristic"]["top_speed"] < mean["aggressive"]["top_speed"]
    assert mean["blocker"]["line_spread"] > max(mean[s]["line_spread"] for s in ("heuristic", "cautious"))
