import numpy as np
import pytest

from envs import multilander_v0
from envs.controllers import NoopController, RandomController
from envs.multilander import multilander as ml
from envs.multilander.heuristic import HeuristicAttacker, HeuristicDescender
from envs.registry import get_env


def descender_alone(controller, seeds):
    """Red descender flies with ``controller``; everyone else noops. Returns (returns, landed flags)."""
    env = multilander_v0.parallel_env(reward="own")
    returns, landed = [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total = 0.0
        while env.agents:
            actions = dict.fromkeys(ml.AGENTS, 0)
            actions["red_descender"] = int(controller.predict(obs["red_descender"])[0])
            obs, r, *_ = env.step(actions)
            total += r["red_descender"]
        x, y, *_, left, right = env.lander_states[0]
        distance = np.hypot(x * ml.X_SCALE, y * ml.Y_SCALE)
        landed.append(distance < 2.0 and left and right)
        returns.append(total)
    return np.array(returns), np.array(landed)


@pytest.fixture(scope="module")
def spaces():
    env = multilander_v0.parallel_env()
    return env.observation_space("red_descender"), env.action_space("red_descender")


def test_heuristic_descender_lands_on_the_pad(spaces):
    returns, landed = descender_alone(HeuristicDescender(*spaces), range(20))
    assert landed.mean() >= 0.8, landed


def test_heuristic_descender_beats_noop_and_random_by_far(spaces):
    seeds = range(8)
    heuristic, _ = descender_alone(HeuristicDescender(*spaces), seeds)
    noop, _ = descender_alone(NoopController(*spaces), seeds)
    random, _ = descender_alone(RandomController(*spaces, rng=np.random.default_rng(0)), seeds)
    for baseline in (noop, random):
        assert heuristic.mean() > baseline.mean() + 0.25 * abs(baseline.mean())


def test_heuristic_team_beats_random_team():
    entry = get_env("lander")
    env = entry.make()
    rng = np.random.default_rng(0)
    red = {a: HeuristicAttacker if a.endswith("attacker") else HeuristicDescender for a in ml.AGENTS[:2]}
    ctrl = {a: cls(env.observation_space(a), env.action_space(a)) for a, cls in red.items()}
    ctrl |= {a: RandomController(env.observation_space(a), env.action_space(a), rng) for a in ml.AGENTS[2:]}
    wins = 0
    for seed in range(6):
        obs, _ = env.reset(seed=seed)
        net = 0.0
        while env.agents:
            obs, r, *_ = env.step({a: ctrl[a].predict(obs[a])[0] for a in ml.AGENTS})
            net += r["red_descender"]
        wins += net > 0
    assert wins >= 5


def test_heuristic_plays_blue_from_the_canonical_view(spaces):
    """The same controller lands blue's descender: side-canonical observations and actions."""
    env = multilander_v0.parallel_env()
    ctrl = HeuristicDescender(*spaces)
    landed = 0
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        while env.agents:
            actions = dict.fromkeys(ml.AGENTS, 0)
            actions["blue_descender"] = int(ctrl.predict(obs["blue_descender"])[0])
            obs, *_ = env.step(actions)
        x, y, *_, left, right = env.lander_states[2]
        landed += np.hypot(x * ml.X_SCALE, y * ml.Y_SCALE) < 2.0 and left and right
    assert landed >= 4
