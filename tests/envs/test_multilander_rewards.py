"""The lander's rewards pay for the task: measured on scripted play over 20 seeds (see MultiLanderEnv's Rewards)."""

from collections.abc import Callable

import numpy as np
import pytest

from envs import multilander_v0
from envs.multilander import multilander as ml
from tests.conftest import selected
from tests.envs.lander_games import descender_alone, team_game

SEEDS = range(20)
SEATS = ("red_descender", "blue_descender")
MARGIN = 10.0  # reward units: each rank is ahead by at least this on every seed


@pytest.fixture(scope="module")
def alone():
    """Own returns of a descender flying alone, per (controller, seat), on SEEDS, under the default shape."""
    return {
        (kind, seat): descender_alone(kind, seat, SEEDS)
        for kind in ("pad", "hover", "noop", "random")
        for seat in SEATS
    }


@pytest.mark.parametrize("seat", SEATS)
def test_pad_lander_beats_hovering_beats_noop_on_every_seed(alone, seat):
    (pad, landed), (hover, _), (noop, _) = alone["pad", seat], alone["hover", seat], alone["noop", seat]
    assert landed.all()
    assert (pad - hover).min() > MARGIN, pad - hover
    assert (hover - noop).min() > MARGIN, hover - noop


@pytest.mark.parametrize("seat", SEATS)
def test_episode_returns_stay_in_the_documented_range(alone, seat):
    for kind in ("pad", "hover", "noop", "random"):
        returns, _ = alone[kind, seat]
        assert returns.min() > -1000 and returns.max() < 300, (kind, returns)


def test_paper_shape_is_the_literal_formula_and_pays_hovering_more_than_landing():
    pad, landed = descender_alone("pad", "red_descender", range(10), reward_shape="paper", frame_skip=1)
    hover, _ = descender_alone("hover", "red_descender", range(10), reward_shape="paper", frame_skip=1)
    assert landed.all() and (hover > pad).all()  # the pathology the task shape fixes


@pytest.mark.parametrize("opponent", ["noop", "random"])
def test_scripted_team_beats_noop_and_random_teams_beyond_the_draw_band(opponent):
    as_red = [team_game("heuristic", opponent, s)["red_descender"] for s in SEEDS]
    as_blue = [team_game(opponent, "heuristic", s)["blue_descender"] for s in SEEDS]
    for nets in (as_red, as_blue):
        assert sum(n > ml.DRAW_BAND for n in nets) >= 19, np.round(nets)


def test_mirror_games_are_draws_under_the_band():
    nets = np.abs([team_game("heuristic", "heuristic", s)["red_descender"] for s in SEEDS])
    assert (nets <= ml.DRAW_BAND).mean() >= 0.9, np.round(nets)
    assert multilander_v0.parallel_env().draw_band == ml.DRAW_BAND
    assert multilander_v0.parallel_env(reward_shape="paper").draw_band == ml.PAPER_DRAW_BAND


def test_attacker_has_a_signal_alone_and_in_the_team_game():
    """Alone (reward "own", others noop) the scripted attacker out-earns a noop one; in the game it raises the net."""
    own_heuristic, own_noop, net_heuristic, net_noop = [], [], [], []
    for seed in range(10):
        env = multilander_v0.parallel_env(reward="own")
        for kind, out in (("heuristic", own_heuristic), ("noop", own_noop)):
            totals = team_game("noop", "noop", seed, reward="own") if kind == "noop" else _attacker_alone(env, seed)
            out.append(totals["red_attacker"])
        with_attacker = team_game("heuristic", "heuristic", seed)["red_descender"]
        net_heuristic.append(with_attacker)
        net_noop.append(_without_red_attacker(seed))
    assert np.mean(own_heuristic) > np.mean(own_noop) + MARGIN
    assert np.median(net_heuristic) > np.median(net_noop) + MARGIN


def _attacker_alone(env, seed):
    from envs.multilander.heuristic import HeuristicAttacker

    attacker = HeuristicAttacker(env.observation_space("red_attacker"), env.action_space("red_attacker"))
    obs, _ = env.reset(seed=seed)
    totals = dict.fromkeys(ml.AGENTS, 0.0)
    while env.agents:
        actions = dict.fromkeys(ml.AGENTS, 0) | {"red_attacker": int(attacker.predict(obs["red_attacker"])[0])}
        obs, rewards, *_ = env.step(actions)
        for a in ml.AGENTS:
            totals[a] += rewards[a]
    return totals


def _without_red_attacker(seed):
    """Heuristic teams, but red's attacker noops: red's net."""
    from tests.envs.lander_games import team

    env = multilander_v0.parallel_env()
    rng = np.random.default_rng(seed)
    drivers = team("heuristic", env, "red", rng) | team("heuristic", env, "blue", rng)
    drivers |= team("noop", env, "red", rng) | {"red_descender": drivers["red_descender"]}
    obs, _ = env.reset(seed=seed)
    net = 0.0
    while env.agents:
        obs, rewards, *_ = env.step({a: int(drivers[a].predict(obs[a])[0]) for a in ml.AGENTS})
        net += rewards["red_descender"]
    return net


def mirror_game_wins() -> tuple[int, int]:
    """Games red and blue won of 300 heuristic-against-heuristic games (the others drawn)."""
    red = blue = 0
    for seed in range(1000, 1300):
        net = team_game("heuristic", "heuristic", seed)["red_descender"]
        red, blue = red + (net > ml.DRAW_BAND), blue + (net < -ml.DRAW_BAND)
    return red, blue


def shared_jobs(items, folders) -> list[tuple[str, Callable, tuple]]:
    """The mirror games, computed once for the tests that share them (tests/conftest.py): seconds of play."""
    return (
        [("lander mirror games", mirror_game_wins, ())]
        if selected(items, test_neither_colour_is_favoured_in_mirror_games)
        else []
    )


@pytest.mark.slow
def test_neither_colour_is_favoured_in_mirror_games(shared):
    """The side is (Chipmunk's contacts are not mirror-exact), the colour must not be: sides are drawn per game.

    With red always on the left, blue won 33 of these 41 decided games; with the side drawn, 22 of 45.
    """
    red, blue = shared.result("lander mirror games")
    assert red + blue >= 20 and min(red, blue) / max(red, blue) > 0.6, (red, blue)


@pytest.mark.parametrize("cost", [None, 250.0])
def test_leaving_the_arena_costs_the_out_of_bounds_cost_once(cost):
    options = {} if cost is None else {"out_of_bounds_cost": cost}
    env = multilander_v0.parallel_env(reward="own", **options)
    env.reset(seed=0)
    paid, left = 0.0, False
    while env.agents:  # the red attacker burns its main engine until the episode ends: it flies out of the top
        _, _, _, _, infos = env.step(dict.fromkeys(ml.AGENTS, 0) | {"red_attacker": ml.MAIN})
        paid += infos["red_attacker"]["reward_bounds"]
        left = left or env.unwrapped.out_of_bounds()[ml.AGENTS.index("red_attacker")]
    assert left and paid == pytest.approx(-(ml.OUT_OF_BOUNDS_COST if cost is None else cost))


@pytest.mark.parametrize("bad", [-1.0, "high", True])
def test_a_bad_out_of_bounds_cost_is_refused(bad):
    with pytest.raises(ValueError, match="out_of_bounds_cost"):
        multilander_v0.parallel_env(out_of_bounds_cost=bad)
