import numpy as np
import pytest

from envs import multilander_v0
from envs.controllers import RandomController
from envs.multilander import multilander as ml
from envs.multilander.heuristic import HeuristicAttacker, HeuristicDescender
from envs.registry import get_env
from tests.envs.lander_games import descender_alone


@pytest.fixture(scope="module")
def spaces():
    env = multilander_v0.parallel_env()
    return env.observation_space("red_descender"), env.action_space("red_descender")


@pytest.mark.parametrize("frame_skip", [4, 1])
def test_heuristic_descender_lands_on_the_pad(frame_skip):
    returns, landed = descender_alone("pad", "red_descender", range(20), frame_skip=frame_skip)
    assert landed.mean() >= 0.9, landed


def test_heuristic_descender_beats_noop_and_random_by_far():
    seeds = range(8)
    heuristic, _ = descender_alone("pad", "red_descender", seeds)
    for baseline in ("noop", "random"):
        returns, _ = descender_alone(baseline, "red_descender", seeds)
        assert heuristic.mean() > returns.mean() + 0.25 * abs(returns.mean())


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
