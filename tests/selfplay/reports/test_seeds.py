"""Comparisons over seeds: scores per run, IQM with intervals, head to head and the verdict, on tables made up here."""

import numpy as np
import pandas as pd
import pytest
from rliable import metrics

from selfplay.reports import seeds


def ratings_and_runs(strength: dict[str, list[float]]):
    """Ratings of arms' runs (one learning side each, two checkpoints) and the runs table."""
    rows, runs = [], []
    for arm, values in strength.items():
        for seed, value in enumerate(values):
            run = f"/x/{arm}_s{seed}"
            runs.append({"arm": arm, "seed": seed, "run": run, "side": "red", "offset": 100})
            for step, bt in ((0, 0.0), (50, value)):
                rows.append({"player": f"{arm}_s{seed}@{step}:red", "run": run, "checkpoint_step": step, "bt": bt})
    rows.append({"player": "random", "run": "", "checkpoint_step": -1, "bt": -50.0})
    ratings = pd.DataFrame(rows).assign(elo=lambda d: d["bt"], win_rate=0.5)
    return ratings, pd.DataFrame(runs)


def games_between(players: pd.DataFrame, p_win: dict[tuple[str, str], float], rng) -> pd.DataFrame:
    """Two-player match-table rows between every pair of final players, the first winning with ``p_win``."""
    final = players[players["session"] == 1]
    rows, k = [], 0
    for a in final.itertuples():
        for b in final.itertuples():
            if a.arm < b.arm:
                for _ in range(4):
                    win = rng.random() < p_win[(a.arm, b.arm)]
                    rows.append(
                        {"game": f"g{k}", "player_a": a.player, "player_b": b.player, "score_a": float(win)}
                        | {"return_a": 10.0 if win else -10.0, "return_b": -10.0 if win else 10.0}
                    )
                    k += 1
    return pd.DataFrame(rows)


def test_scores_per_run_count_sessions_and_steps_from_the_offset():
    ratings, runs = ratings_and_runs({"a": [10, 20, 30]})
    players = seeds.learning_players(ratings, runs)
    assert "random" not in set(players["player"])
    scores = seeds.run_scores(players)
    assert list(scores["session"].unique()) == [0, 1] and list(scores["step"].unique()) == [100, 150]
    final = seeds.final_scores(scores)
    assert list(final["bt"]) == [10, 20, 30]


def test_arm_summary_is_rliables_iqm_with_a_reproducible_interval():
    final = pd.DataFrame({"arm": ["a"] * 5 + ["b"] * 5, "bt": [1, 2, 3, 4, 100, 5, 5, 5, 5, 5]})
    one = seeds.arm_summary(final, "bt", reps=500, seed=3)
    assert one.set_index("arm").loc["a", "iqm"] == pytest.approx(metrics.aggregate_iqm(np.array([[1, 2, 3, 4, 100]]).T))
    row = one.set_index("arm").loc["a"]
    assert row["ci_low"] <= row["iqm"] <= row["ci_high"] and row["median"] == 3
    assert one.set_index("arm").loc["b", ["ci_low", "ci_high"]].tolist() == [5, 5]  # every seed alike
    pd.testing.assert_frame_equal(one, seeds.arm_summary(final, "bt", reps=500, seed=3))


@pytest.mark.parametrize(
    "p_win, expected",
    [(1.0, "a beats b"), (0.0, "b beats a"), (0.5, seeds.NO_DIFFERENCE)],
)
def test_head_to_head_verdict_follows_the_interval_over_seeds(p_win, expected):
    ratings, runs = ratings_and_runs({"a": [10, 20, 30], "b": [5, 15, 25]})
    players = seeds.learning_players(ratings, runs)
    rng = np.random.default_rng(0)
    games = games_between(players, {("a", "b"): p_win}, rng)
    if p_win == 0.5:  # a draw every game: no difference to detect
        games["score_a"] = 0.5
    h2h = seeds.head_to_head(seeds.pair_results(games), players, reps=500)
    row = h2h.iloc[0]
    assert (row["arm_a"], row["arm_b"], row["seed_pairs"], row["games"]) == ("a", "b", 9, 36)
    assert row["verdict"] == expected
    assert row["ci_low"] <= row["win_rate_a"] <= row["ci_high"]
    # a's ratings 10/20/30 against b's 5/15/25: a seed of a rates higher in 6 of 9 pairs
    assert row["p_improvement"] == pytest.approx(6 / 9)


def test_a_single_seed_gives_no_interval_and_so_no_verdict():
    ratings, runs = ratings_and_runs({"a": [10], "b": [5]})
    players = seeds.learning_players(ratings, runs)
    games = games_between(players, {("a", "b"): 1.0}, np.random.default_rng(0))
    row = seeds.head_to_head(seeds.pair_results(games), players, reps=200).iloc[0]
    assert row["win_rate_a"] == 1.0 and np.isnan(row["ci_low"]) and row["verdict"] == seeds.NO_DIFFERENCE


def test_pair_results_give_every_race_pair_from_both_sides():
    race = pd.DataFrame([{"game": "r", "players": ["x", "y", "z"], "places": [2, 1, 3], "returns": [1.0, 2.0, 0.0]}])
    out = seeds.pair_results(race)
    assert len(out) == 6
    assert out.set_index(["player", "opponent"]).loc[("x", "y"), "score"] == 0.0
    assert out.set_index(["player", "opponent"]).loc[("x", "z"), ["score", "return"]].tolist() == [1.0, 1.0]
