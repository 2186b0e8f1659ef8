"""Comparisons over seeds: scores per run, intervals, head to head and the verdict, on tables made up here; and
by simulation, the coverage of every interval the experiment report prints and the error rate of its verdicts."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from selfplay.commands.reports import seeds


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


def test_arm_summary_is_the_mean_with_students_t_interval():
    final = pd.DataFrame({"arm": ["a"] * 5 + ["b"] * 5, "bt": [1, 2, 3, 4, 100, 5, 5, 5, 5, 5]})
    summary = seeds.arm_summary(final, "bt").set_index("arm")
    v = np.array([1, 2, 3, 4, 100.0])
    half = stats.t.ppf(0.975, 4) * v.std(ddof=1) / np.sqrt(5)
    assert summary.loc["a", ["mean", "ci_low", "ci_high"]].tolist() == pytest.approx([22, 22 - half, 22 + half])
    assert summary.loc["a", "median"] == 3 and summary.loc["a", ["min", "max"]].tolist() == [1, 100]
    assert summary.loc["b", ["ci_low", "ci_high"]].tolist() == [5, 5]  # every seed alike
    assert summary.index[0] == "a"  # ranked by the mean


@pytest.mark.parametrize(
    "p_win, expected",
    [(1.0, "a beats b"), (0.0, "b beats a"), (0.5, seeds.NO_DIFFERENCE)],
)
def test_head_to_head_verdict_follows_the_test_over_seeds(p_win, expected):
    ratings, runs = ratings_and_runs({"a": [10, 20, 30], "b": [5, 15, 25]})
    players = seeds.learning_players(ratings, runs)
    rng = np.random.default_rng(0)
    games = games_between(players, {("a", "b"): p_win}, rng)
    if p_win == 0.5:  # a draw every game: no difference to detect
        games["score_a"] = 0.5
    h2h = seeds.head_to_head(seeds.pair_results(games), players)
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
    row = seeds.head_to_head(seeds.pair_results(games), players).iloc[0]
    assert row["win_rate_a"] == 1.0 and np.isnan(row["ci_low"]) and row["verdict"] == seeds.NO_DIFFERENCE


def test_pair_results_give_every_race_pair_from_both_sides():
    race = pd.DataFrame([{"game": "r", "players": ["x", "y", "z"], "places": [2, 1, 3], "returns": [1.0, 2.0, 0.0]}])
    out = seeds.pair_results(race)
    assert len(out) == 6
    assert out.set_index(["player", "opponent"]).loc[("x", "y"), "score"] == 0.0
    assert out.set_index(["player", "opponent"]).loc[("x", "z"), ["score", "return"]].tolist() == [1.0, 1.0]


# --- by simulation: coverage at the seeds studies here run, and the verdicts' error rates ---------------------
SIMULATIONS = 2000
SEED_COUNTS = (3, 5, 10)


def crossed_scores(rng, n: int, rate: float, spread_a: float, spread_b: float, games: int) -> np.ndarray:
    """An n x n matrix of A's mean score against each seed of B: ``games`` games per pair, won with probability
    ``rate`` + A's seed effect + B's seed effect (uniform, mean 0), draws impossible."""
    a = rng.uniform(-spread_a, spread_a, n)[:, None]
    b = rng.uniform(-spread_b, spread_b, n)[None, :]
    return rng.binomial(games, np.clip(rate + a + b, 0, 1)) / games


@pytest.mark.parametrize("n", SEED_COUNTS)
def test_the_t_interval_over_seeds_covers_at_its_level(n):
    """An arm's score and a score against an anchor: normal seed scores around a known mean. (Skewed scores cost
    some coverage at 3 seeds: about 0.93 for a gamma of shape 4, measured apart.)"""
    rng = np.random.default_rng(n)
    covered = 0
    for _ in range(SIMULATIONS):
        _, low, high = seeds.t_interval(rng.normal(3.0, 2.0, n))
        covered += low <= 3.0 <= high
    assert covered / SIMULATIONS >= 0.93, (n, covered / SIMULATIONS)


@pytest.mark.parametrize("n", SEED_COUNTS)
@pytest.mark.parametrize(
    "spread_a, spread_b, games",
    [(0.2, 0.2, 4), (0.3, 0.0, 4), (0.0, 0.0, 2), (0.05, 0.3, 16)],
    ids=["both arms' seeds", "A's seeds only", "the games only", "B's seeds mostly"],
)
def test_the_head_to_head_interval_covers_at_its_level(n, spread_a, spread_b, games):
    rng = np.random.default_rng([n, games])
    covered = 0
    for _ in range(SIMULATIONS):
        low, high = seeds.crossed_mean(crossed_scores(rng, n, 0.6, spread_a, spread_b, games)).interval()
        covered += low <= 0.6 <= high
    assert covered / SIMULATIONS >= 0.93, covered / SIMULATIONS


@pytest.mark.parametrize("n", SEED_COUNTS)
def test_the_beats_rule_errs_at_most_five_percent_under_a_null(n):
    """Arms equally strong (a true win rate of 0.5): one comparison says "beats" at most 5% of the time, and of
    three null comparisons in one report (Holm), at least one does at most 5% of the time."""
    rng = np.random.default_rng(100 + n)
    wrong, any_wrong = 0, 0
    for _ in range(SIMULATIONS):
        tests = [seeds.crossed_mean(crossed_scores(rng, n, 0.5, 0.2, 0.2, 4)) for _ in range(3)]
        p = [t.p_value() for t in tests]
        wrong += seeds.verdict("a", "b", tests[0].mean, p[0]) != seeds.NO_DIFFERENCE
        verdicts = [seeds.verdict("a", "b", t.mean, q) for t, q in zip(tests, seeds.holm(p))]
        any_wrong += any(v != seeds.NO_DIFFERENCE for v in verdicts)
    assert wrong / SIMULATIONS <= 0.05 and any_wrong / SIMULATIONS <= 0.05, (wrong, any_wrong)


def test_holm_adjusts_in_step_down_order():
    assert seeds.holm([0.01, 0.04, 0.03, np.nan]).tolist()[:3] == pytest.approx([0.03, 0.06, 0.06])
    assert np.isnan(seeds.holm([0.01, np.nan])[1]) and seeds.holm([0.01, np.nan])[0] == 0.01


@pytest.mark.parametrize("n", (5, 10))
def test_a_difference_of_the_detectable_size_is_found_most_of_the_time(n):
    """With the standard error known, a true win rate ``detectable`` away from 0.5 is declared at about the stated
    power (80%; the estimated error of few seeds costs some of it)."""
    rng = np.random.default_rng(200 + n)
    trials = [seeds.crossed_mean(crossed_scores(rng, n, 0.5, 0.2, 0.2, 4)) for _ in range(SIMULATIONS)]
    se = float(np.std([t.mean for t in trials]))
    effect = seeds.detectable(se, n - 1)
    found = 0
    for _ in range(SIMULATIONS):
        t = seeds.crossed_mean(crossed_scores(rng, n, 0.5 + effect, 0.2, 0.2, 4))
        found += seeds.verdict("a", "b", t.mean, t.p_value()) == "a beats b"
    assert found / SIMULATIONS >= 0.7, (effect, found / SIMULATIONS)
    assert seeds.detectable(se, n - 1, tests=3) > effect  # Holm's strictest step asks for more


def test_arms_are_kept_to_the_sides_every_arm_trains():
    runs = pd.DataFrame(
        [{"arm": "sct", "seed": 0, "run": "s", "side": side} for side in ("red", "blue")]
        + [{"arm": "fot", "seed": 0, "run": "f", "side": "red"}]
    )
    kept, sides = seeds.common_sides(runs)
    assert sides == ["red"] and set(kept["side"]) == {"red"} and len(kept) == 2
    both = runs[runs["arm"] == "sct"]
    assert seeds.common_sides(both)[1] == [] and len(seeds.common_sides(both)[0]) == 2  # nothing to align


def test_each_arm_reports_where_it_started_and_how_far_it_moved_and_unequal_starts_are_named():
    scores = pd.DataFrame(
        [
            {"arm": arm, "seed": seed, "session": session, "bt": start + session * gain + seed}
            for arm, start, gain in (("a", 0.0, 10.0), ("b", 0.0, 4.0), ("c", 50.0, 0.0))
            for seed in range(3)
            for session in (0, 1, 2)
        ]
    )
    changes = seeds.arm_changes(scores, "bt").set_index("arm")
    assert changes.loc["a", ["start", "change"]].tolist() == [1.0, 20.0]
    assert changes.loc["b", "change"] == 8.0 and changes.loc["b", "change_low"] == 8.0  # every seed alike
    assert [(a, b) for a, b, _ in seeds.unequal_starts(scores, "bt")] == [("a", "c"), ("b", "c")]
    one_seed = scores[scores["seed"] == 0]  # one value an arm: no spread, so nothing to test (not p = 0)
    assert seeds.unequal_starts(one_seed, "bt") == []


def test_a_tournament_of_last_checkpoints_says_nothing_about_starts():
    scores = pd.DataFrame(
        [{"arm": a, "seed": s, "session": 0, "bt": 10.0 * s + (a == "b") * 99} for a in "ab" for s in (0, 1)]
    )
    assert seeds.arm_changes(scores, "bt").empty and seeds.unequal_starts(scores, "bt") == []
