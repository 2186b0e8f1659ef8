from collections.abc import Callable

import numpy as np
import pandas as pd
import pytest
import scipy.stats

from selfplay.run import scripted_player
from tests.conftest import selected
from tournaments import ratings as R


def games_from(results: list[tuple[str, str, float]]) -> pd.DataFrame:
    return pd.DataFrame(results, columns=["player_a", "player_b", "score_a"])


def simulate(strengths: dict[str, float], games_per_pair: int, rng) -> pd.DataFrame:
    rows = []
    names = sorted(strengths)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            p = R.expected_score(strengths[a], strengths[b])
            rows += [(a, b, float(rng.random() < p)) for _ in range(games_per_pair)]
    return games_from(rows)


def test_expected_score_and_elo_update_are_zero_sum():
    assert R.expected_score(0, 0) == 0.5
    assert R.expected_score(400, 0) == pytest.approx(10 / 11)
    games = games_from([("a", "b", 1.0)] * 5 + [("b", "c", 0.5)] * 5)
    ratings = R.elo(games, rounds=50, rng=np.random.default_rng(1))
    assert ratings.sum() == pytest.approx(0.0, abs=1e-9)  # every update moves both players by the same amount
    assert ratings["a"] > 0 > ratings["b"]


def test_elo_first_round_matches_algorithm_2():
    games = games_from([("a", "b", 1.0)])
    ratings = R.elo(games, rounds=1, k=32, initial=0)
    assert sorted(ratings.round(6).tolist()) == [-16.0, 16.0]


def test_elo_prefers_close_opponents():
    games = games_from([("a", "b", 1.0), ("a", "c", 1.0), ("b", "c", 1.0)] * 3)
    counts = {"close": 0}
    for seed in range(200):
        r = R.elo(games, rounds=60, rng=np.random.default_rng(seed))
        counts["close"] += abs(r["a"] - r["b"]) < abs(r["a"] - r["c"])
    assert counts["close"] > 100  # pairs near in rating meet more: a stays closer to b than to c


def test_elo_is_reproducible_with_a_seed():
    games = simulate({"a": 100, "b": 0, "c": -100}, 10, np.random.default_rng(0))
    one = R.elo(games, rng=np.random.default_rng(3))
    two = R.elo(games, rng=np.random.default_rng(3))
    pd.testing.assert_series_equal(one, two)


def test_bt_recovers_order_and_is_order_independent():
    strengths = {"a": 300, "b": 100, "c": 0, "d": -200}
    games = simulate(strengths, 60, np.random.default_rng(0))
    bt = R.bradley_terry(games)
    assert list(bt.sort_values(ascending=False).index) == ["a", "b", "c", "d"]
    reversed_games = games.iloc[::-1].reset_index(drop=True)
    pd.testing.assert_series_equal(bt, R.bradley_terry(reversed_games))


STRENGTHS = {"a": 150, "b": 0, "c": -150}


def intervals_covering_the_truth() -> tuple[int, int]:
    """Of the bootstrap intervals of a and c over 30 simulated tournaments, how many hold the true strength."""
    covered = total = 0
    for t in range(30):
        rng = np.random.default_rng(100 + t)
        games = simulate(STRENGTHS, 40, rng)
        ci = R.bootstrap_bradley_terry(games, anchor=("b", 0.0), n=60, rng=rng)
        for p in ("a", "c"):
            total += 1
            covered += ci.loc[p, "ci_low"] <= STRENGTHS[p] <= ci.loc[p, "ci_high"]
    return covered, total


def shared_jobs(items, folders) -> list[tuple[str, Callable, tuple]]:
    """The simulated tournaments, computed once for the tests that share them (tests/conftest.py): seconds of fits."""
    test = test_bt_intervals_cover_truth_about_95_percent
    return [("bt interval coverage", intervals_covering_the_truth, ())] if selected(items, test) else []


def test_bt_intervals_cover_truth_about_95_percent(shared):
    covered, total = shared.result("bt interval coverage")
    assert total == 60 and 0.8 <= covered / total <= 1.0


def test_symmetric_results_give_equal_ratings_and_winner_ranks_first():
    games = games_from([("a", "b", 1.0), ("b", "a", 1.0), ("a", "b", 0.5)] * 4)
    bt = R.bradley_terry(games)
    assert bt["a"] == pytest.approx(bt["b"])
    sweep = games_from([("w", "x", 1.0), ("w", "y", 1.0), ("x", "y", 0.5), ("y", "x", 1.0), ("x", "w", 0.0)] * 3)
    bt = R.bradley_terry(sweep)
    elo = R.elo(sweep, rng=np.random.default_rng(0))
    nash = R.nash_averaging(R.crossplay(sweep))
    assert bt.idxmax() == "w" and elo.idxmax() == "w" and nash["nash_skill"].idxmax() == "w"
    assert np.isfinite(bt["w"])  # the prior keeps an unbeaten player finite


def test_anchor_pins_a_rating():
    games = simulate({"a": 100, "random": 0}, 30, np.random.default_rng(0))
    bt = R.bradley_terry(games, anchor=("random", 0.0))
    assert bt["random"] == 0.0 and bt["a"] > 0


def test_disconnected_graph_is_reported():
    games = games_from([("a", "b", 1.0), ("c", "d", 0.0)])
    with pytest.raises(R.DisconnectedError, match="disconnected"):
        R.bradley_terry(games)


def test_crossplay_and_nash_on_rock_paper_scissors():
    games = games_from([("r", "s", 1.0), ("s", "p", 1.0), ("p", "r", 1.0)] * 2)
    cross = R.crossplay(games)
    assert cross.loc["r", "s"] == 1.0 and cross.loc["s", "r"] == 0.0
    nash = R.nash_averaging(cross)
    np.testing.assert_allclose(nash["nash_prob"], 1 / 3, atol=1e-3)
    np.testing.assert_allclose(nash["nash_skill"], 0.0, atol=1e-3)


def test_nash_entropy_is_maximal_among_equilibria():
    # a and b are clones that beat c: every mixture of a and b is Nash; max entropy splits evenly
    games = games_from([("a", "c", 1.0), ("b", "c", 1.0), ("a", "b", 0.5)] * 2)
    nash = R.nash_averaging(R.crossplay(games))
    assert nash.loc["a", "nash_prob"] == pytest.approx(0.5, abs=1e-3)
    assert nash.loc["c", "nash_prob"] == pytest.approx(0.0, abs=1e-3)
    assert scipy.stats.entropy(nash["nash_prob"]) == pytest.approx(np.log(2), abs=1e-3)


def test_nash_of_scripted_strategies_played_matches_a_linear_program():
    """Rock-paper-scissors-well played by its pure strategies (tests/matrix_game.py): the Nash distribution from the
    payoff table of those games is a maximin solution found independently by a linear program, uniform over paper,
    scissors and well (rock is dominated)."""
    from scipy.optimize import linprog

    from tests import matrix_game
    from tournaments.matches import PolicyCache, plan_matches, play_batched
    from tournaments.store import records_frame

    entry = matrix_game.entry()
    players = [scripted_player(name) for name in matrix_game.MOVES]
    records: list = []
    play_batched(plan_matches(players, seeds=2), entry, {"well": True}, PolicyCache({}), records.append)
    matrix = R.crossplay(R.pairwise(records_frame(records)))
    nash = R.nash_averaging(matrix)["nash_prob"]
    # maximin by a linear program: maximise v subject to (P^T p)_j >= v for every column j, sum p = 1, p >= 0
    payoff = matrix.fillna(0.5).to_numpy() - 0.5
    n = len(payoff)
    lp = linprog(
        np.r_[np.zeros(n), -1.0],
        A_ub=np.c_[-payoff.T, np.ones(n)],
        b_ub=np.zeros(n),
        A_eq=np.r_[np.ones(n), 0.0][None, :],
        b_eq=[1.0],
        bounds=[(0, 1)] * n + [(None, None)],
    )
    assert lp.success and lp.x[-1] == pytest.approx(0.0, abs=1e-9)  # a symmetric game's value
    np.testing.assert_allclose(nash.to_numpy(), lp.x[:n], atol=1e-3)
    expected = {"rock": 0.0, "paper": 1 / 3, "scissors": 1 / 3, "well": 1 / 3}
    np.testing.assert_allclose(nash.to_numpy(), [expected[p] for p in nash.index], atol=1e-3)
