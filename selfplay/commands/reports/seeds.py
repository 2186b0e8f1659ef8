"""Comparisons of training configs with the training seed as the unit: pure functions over tidy tables.

A run (one arm, one seed) is scored by its learning sides' ratings in one
tournament over every run; an arm is summarised over its seeds, and two arms
are compared head to head by the share of games the first wins, averaged over
every pair of their seeds.

The intervals must hold at the 3 to 10 seeds a study here runs, so none is a
bootstrap: with 3 seeds a percentile bootstrap returns exactly [min, max]
(each extreme is resampled three times in a row with probability 1/27), and its
coverage on normal data is about 67%. Instead:

- **An arm's score** (:func:`t_interval`): the mean over seeds with Student's t
  interval, n - 1 degrees of freedom. Exact for normal seed scores; skewed ones
  cost a little at 3 seeds (about 0.93 for a gamma of shape 4).
- **A's win rate over B** (:func:`crossed_mean`): the seeds x seeds matrix of
  A's mean score against each seed of B has two random factors, A's seed and
  B's seed. Its standard error is taken from the spread of the row means (A's
  seeds) plus that of the column means (B's seeds), which counts the game-level
  noise twice and so errs wide, with the smaller arm's seeds less one as the
  degrees of freedom (the conservative end of Welch-Satterthwaite).
- **"A beats B"**: the t test of that win rate against one half, its p values
  corrected together over every pair of one report (Holm's step-down, which
  holds for any dependence between the tests).
- **The smallest detectable difference** (:func:`detectable`): the distance
  from one half a true win rate must have for the test to find it with 80%
  power at Holm's strictest level, from the same standard error; it gives
  "no detectable difference" a size.

tests/selfplay/commands/reports/test_seeds.py checks by simulation that every interval
covers at least 93% of the time at 3, 5 and 10 seeds (nominal 95%) and that the
"beats" rule errs under a null at most 5% of the time. The probability of
improvement, P(a seed of A rates above a seed of B) (rliable's, Agarwal et al.
2021), is reported as a description, without an interval.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
from rliable import metrics
from scipy import stats

from selfplay.commands.reports.stats import CONFIDENCE, clip_outliers
from tournaments.ratings import finishes, pair_score

NO_DIFFERENCE = "no detectable difference at this budget"
ALPHA = 0.05
"""The family-wise error rate of one report's verdicts (Holm)."""
POWER = 0.8
"""The power at which :func:`detectable` sizes the smallest difference a study can find."""


def learning_players(ratings: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """The rated players that are ``runs``' learning sides: ratings rows with the run's arm and seed, and the
    checkpoint's ``session`` (0 for the run's first checkpoint, 1 for the next, ...).

    :param ratings: the tournament's ratings, one row per player (``player`` ``RUN@STEP:SIDE``, ``run``,
        ``checkpoint_step``, the rating columns); scripted players (empty ``run``) are left out
    :param runs: one row per (arm, seed, run, side) judged, and optionally the run's ``offset``: env steps trained
        before its step 0 (by the run it started from), added to ``step``, the checkpoint's place in training.
        Runs are matched by their resolved folder path
    """
    keys = runs.assign(run_key=runs["run"].map(_key))
    if "offset" not in keys:
        keys["offset"] = 0
    rated = ratings[ratings["run"].astype(str) != ""].copy()
    rated["run_key"] = rated["run"].astype(str).map(_key)
    rated["side"] = rated["player"].str.rsplit(":", n=1).str[1]
    out = rated.merge(keys[["run_key", "side", "arm", "seed", "offset"]], on=["run_key", "side"])
    out["session"] = out.groupby("run_key")["checkpoint_step"].rank(method="dense").astype(int) - 1
    out["step"] = out["checkpoint_step"] + out["offset"]
    return out.drop(columns=["run_key", "offset"]).reset_index(drop=True)


def _key(path) -> str:
    return str(Path(str(path)).resolve())


def run_scores(players: pd.DataFrame) -> pd.DataFrame:
    """One row per (arm, seed, session): its learning sides' mean ratings and win rate.

    :param players: from :func:`learning_players`; of ``bt``, ``elo`` and ``win_rate`` those present are averaged,
        and ``step`` is the session's latest
    """
    keep = [c for c in ("bt", "elo", "win_rate") if c in players]
    grouped = players.groupby(["arm", "seed", "session"], sort=True)
    out = grouped[keep].mean().join(grouped["step"].max())
    return out.reset_index()


def final_scores(scores: pd.DataFrame) -> pd.DataFrame:
    """Each run's row at its last session.

    :param scores: from :func:`run_scores`
    """
    last = scores.groupby(["arm", "seed"])["session"].transform("max")
    return scores[scores["session"] == last].reset_index(drop=True)


def t_interval(values) -> tuple[float, float, float]:
    """The mean of ``values`` (one per seed) and Student's t 95% interval; NaN bounds with fewer than 2.

    :param values: 1-D numbers, one per seed; non-finite ones are dropped (all NaN without any left)
    :return: (mean, low, high)
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return np.nan, np.nan, np.nan
    mean = float(v.mean())
    if len(v) < 2:
        return mean, np.nan, np.nan
    half = float(stats.t.ppf(0.5 + CONFIDENCE / 2, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))
    return mean, mean - half, mean + half


class CrossedMean(NamedTuple):
    """The mean of a seeds x seeds matrix, its standard error and degrees of freedom (:func:`crossed_mean`)."""

    mean: float
    se: float
    df: int

    def interval(self, confidence: float = CONFIDENCE) -> tuple[float, float]:
        """The mean's two-sided Student's t interval at ``confidence`` ((nan, nan) without a standard error).

        :param confidence: coverage in (0, 1), default 0.95
        :return: (low, high)
        """
        if not np.isfinite(self.se):
            return np.nan, np.nan
        half = float(stats.t.ppf(0.5 + confidence / 2, self.df) * self.se)
        return self.mean - half, self.mean + half

    def p_value(self, null: float = 0.5) -> float:
        """Two-sided p of the t test of the mean against ``null``.

        :param null: the mean under the null hypothesis; 0.5 for a win rate (neither arm better)
        :return: the p value; NaN without a standard error, 1 or 0 with a zero one (mean at or off ``null``)
        """
        if not np.isfinite(self.se):
            return np.nan
        if self.se == 0:
            return 1.0 if self.mean == null else 0.0
        return float(2 * stats.t.sf(abs(self.mean - null) / self.se, self.df))


def crossed_mean(matrix: np.ndarray) -> CrossedMean:
    """The mean of ``matrix`` (rows: seeds of A, columns: seeds of B; NaN where a pair has no games) with a
    standard error over both arms' seeds; NaN error with fewer than 2 seeds on either side.

    :param matrix: 2-D, one row per seed of A and one column per seed of B, e.g. A's mean score against that seed
        of B; a row or column of NaN only does not count as a seed
    """
    m = np.asarray(matrix, dtype=float)
    rows, columns = np.nanmean(m, axis=1), np.nanmean(m, axis=0)
    rows, columns = rows[np.isfinite(rows)], columns[np.isfinite(columns)]
    mean = float(np.nanmean(m))
    if len(rows) < 2 or len(columns) < 2:
        return CrossedMean(mean, np.nan, 0)
    se = float(np.sqrt(rows.var(ddof=1) / len(rows) + columns.var(ddof=1) / len(columns)))
    return CrossedMean(mean, se, min(len(rows), len(columns)) - 1)


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjusted p values (NaN stays NaN and does not count as a test).

    :param p_values: 1-D raw p values of one family of tests
    :return: the adjusted p values in the same order, each at most 1
    """
    p = np.asarray(p_values, dtype=float)
    out = np.full(len(p), np.nan)
    tested = np.flatnonzero(np.isfinite(p))
    order = tested[np.argsort(p[tested], kind="stable")]
    running = 0.0
    for rank, k in enumerate(order):
        running = max(running, min(1.0, (len(order) - rank) * p[k]))
        out[k] = running
    return out


def detectable(se: float, df: int, tests: int = 1) -> float:
    """The smallest distance of a true mean from the null that a two-sided t test at ``ALPHA / tests`` (Holm's
    strictest step) finds with probability ``POWER``, for this standard error.

    :param se: standard error of the mean, e.g. :attr:`CrossedMean.se`
    :param df: its degrees of freedom; below 1 (or a NaN ``se``) gives NaN
    :param tests: tests in the Holm family (the pairs of one report)
    :return: the distance, in the mean's units (for a win rate: from 0.5)
    """
    if not np.isfinite(se) or df < 1:
        return np.nan
    return float((stats.t.ppf(1 - ALPHA / tests / 2, df) + stats.t.ppf(POWER, df)) * se)


def arm_summary(final: pd.DataFrame, metric: str) -> pd.DataFrame:
    """Per arm, over its seeds' final ``metric``: the mean with its t 95% interval, the median and the range.

    :param final: one row per run, from :func:`final_scores`
    :param metric: the score column, ``bt`` or ``elo``
    :return: one row per arm, best mean first
    """
    rows = []
    for arm, part in final.groupby("arm", sort=False):
        v = part[metric].to_numpy(float)
        mean, low, high = t_interval(v)
        rows.append(
            {"arm": arm, "seeds": len(v), "mean": mean, "ci_low": low, "ci_high": high}
            | {"median": float(np.median(v)), "min": v.min(), "max": v.max()}
        )
    return pd.DataFrame(rows).sort_values("mean", ascending=False).reset_index(drop=True)


def common_sides(runs: pd.DataFrame) -> tuple[pd.DataFrame, list[str]]:
    """``runs`` (one row per arm, seed, run and judged side) kept to the sides every arm judges, so that arms are
    scored like for like (sct trains red and blue, fot red only: both are scored on red); and those sides, or no
    sides when the arms share none or judge the same ones already (then ``runs`` is returned whole).

    :param runs: one row per (arm, seed, run, side), with columns ``arm`` and ``side``
        (:func:`~selfplay.commands.reports.experiment.judged_runs`)
    """
    by_arm = [set(part["side"]) for _, part in runs.groupby("arm", sort=False)]
    common = set.intersection(*by_arm) if by_arm else set()
    if not common or all(sides == common for sides in by_arm):
        return runs, []
    return runs[runs["side"].isin(common)].reset_index(drop=True), sorted(common)


def _first_sessions(scores: pd.DataFrame) -> pd.DataFrame:
    """Each run's first rated session, for the arms whose runs were rated at more than one (a tournament of the
    last checkpoints only has nothing to say about where training started)."""
    sessions = scores.groupby(["arm", "seed"])["session"]
    several = scores.groupby("arm")["session"].transform("nunique") > 1
    return scores[several & (scores["session"] == sessions.transform("min"))]


def arm_changes(scores: pd.DataFrame, metric: str) -> pd.DataFrame:
    """Per arm rated at several sessions, over its seeds: the score at the first session (where training
    started), and each seed's change from there to its final session, both as means with Student's t 95%
    intervals.

    :param scores: from :func:`run_scores`
    :param metric: the score column, ``bt`` or ``elo``
    """
    first = _first_sessions(scores)
    final = final_scores(scores).set_index(["arm", "seed"])[metric].rename("final")
    paired = first.set_index(["arm", "seed"])[metric].rename("start").to_frame().join(final)
    rows = []
    for arm, part in paired.groupby("arm", sort=False):
        start, start_low, start_high = t_interval(part["start"])
        change, low, high = t_interval(part["final"] - part["start"])
        rows.append(
            {"arm": arm, "start": start, "start_low": start_low, "start_high": start_high}
            | {"change": change, "change_low": low, "change_high": high}
        )
    columns = ["arm", "start", "start_low", "start_high", "change", "change_low", "change_high"]
    return pd.DataFrame(rows, columns=columns)


def unequal_starts(scores: pd.DataFrame, metric: str) -> list[tuple[str, str, float]]:
    """Pairs of arms whose first-session scores differ (Welch's t test, p < ``ALPHA``), with the p value.

    :param scores: from :func:`run_scores`; only arms rated at several sessions count
    :param metric: the score column, ``bt`` or ``elo``
    :return: (arm, other arm, p) per differing pair; p is 0 where every seed of each arm (at least 2 each) scores
        the same and the two arms differ. An arm of one seed is compared with none: one value has no spread to test
    """
    first = _first_sessions(scores)
    groups = {arm: part[metric].to_numpy(float) for arm, part in first.groupby("arm", sort=False)}
    found = []
    for a, b in itertools.combinations(groups, 2):
        x, y = groups[a], groups[b]
        if len(x) < 2 or len(y) < 2 or (x.std() == 0 and y.std() == 0):
            differ = len(x) >= 2 and len(y) >= 2 and x.std() == y.std() == 0 and x.mean() != y.mean()
            if differ:
                found.append((a, b, 0.0))
            continue
        p = float(stats.ttest_ind(x, y, equal_var=False).pvalue)
        if p < ALPHA:
            found.append((a, b, p))
    return found


def curves(scores: pd.DataFrame, metric: str) -> pd.DataFrame:
    """Per arm and session: the median and interquartile range over seeds of ``metric`` (seed 003's protocol).

    :param scores: from :func:`run_scores`
    :param metric: the score column, ``bt`` or ``elo``
    :return: columns arm, session, step (the median over seeds), seeds, median, q25, q75
    """
    g = scores.groupby(["arm", "session"])
    out = pd.DataFrame(
        {
            "step": g["step"].median(),
            "seeds": g[metric].size(),
            "median": g[metric].median(),
            "q25": g[metric].quantile(0.25),
            "q75": g[metric].quantile(0.75),
        }
    )
    return out.reset_index()


def pair_results(matches: pd.DataFrame) -> pd.DataFrame:
    """Every game from each player's side against each other player: game, player, opponent, score (1 / 0.5 /
    0), the player's return, and whether the player and the opponent reached the game's goal at the end
    (``EnvEntry.goals``; NaN without one). A race of N cars gives N * (N - 1) rows.

    :param matches: the tournament's match table, one row per game (``game``, the players and their places or
        ``score_a``, and optionally ``returns`` / ``return_a``, ``return_b`` and ``goals``)
    """
    rows = []
    for game in matches.itertuples(index=False):
        players, places = finishes(game)
        returns = getattr(game, "returns", None)
        if not isinstance(returns, list):
            returns = [getattr(game, "return_a", np.nan), getattr(game, "return_b", np.nan)]
        goals = getattr(game, "goals", None)
        if not isinstance(goals, list | np.ndarray):  # a game without a goal, or a table from before goals
            goals = [np.nan] * len(players)
        for i, j in itertools.permutations(range(len(players)), 2):
            rows.append(
                {
                    "game": game.game,
                    "player": players[i],
                    "opponent": players[j],
                    "score": pair_score(places[i], places[j]),
                    "return": returns[i],
                    "goal": float(goals[i]),
                    "opponent_goal": float(goals[j]),
                }
            )
    return pd.DataFrame(rows, columns=["game", "player", "opponent", "score", "return", "goal", "opponent_goal"])


def _between(results: pd.DataFrame, players: pd.DataFrame) -> pd.DataFrame:
    """``results`` of learning players against learning players, each side with its arm, seed and session."""
    who = players.set_index("player")[["arm", "seed", "session", "checkpoint_step"]]
    out = results.join(who, on="player", how="inner").join(who.add_prefix("opp_"), on="opponent", how="inner")
    return out.reset_index(drop=True)


def head_to_head(results: pd.DataFrame, players: pd.DataFrame) -> pd.DataFrame:
    """Every pair of arms at their final checkpoints: A's win rate over B (the mean over seed pairs of A's mean
    score against that seed of B, draws counting half) with its 95% interval over both arms' seeds
    (:func:`crossed_mean`), the t test's p value against one half and its Holm correction over every pair, the
    smallest difference from one half the pair could show (:func:`detectable`), A's mean return in those
    games, the probability of improvement of A's final rating over B's, and the verdict.

    :param results: from :func:`pair_results`
    :param players: from :func:`learning_players` (needs the ``bt`` column); arms are paired in sorted order, A
        before B
    :return: one row per pair of arms that played each other
    """
    last = players["session"] == players.groupby(["arm", "seed"])["session"].transform("max")
    games = _between(results, players[last])
    ratings = players[last].groupby(["arm", "seed"])["bt"].mean()
    arms = list(dict.fromkeys(players.sort_values("arm", kind="stable")["arm"]))
    rows = []
    for a, b in itertools.combinations(arms, 2):
        ab = games[(games["arm"] == a) & (games["opp_arm"] == b)]
        if ab.empty:
            continue
        matrix = ab.pivot_table(index="seed", columns="opp_seed", values="score", aggfunc="mean").to_numpy(float)
        rate = crossed_mean(matrix)
        low, high = np.clip(rate.interval(), 0.0, 1.0)  # a win rate lies in [0, 1]: clipping keeps the coverage
        x, y = ratings[a].to_numpy(float), ratings[b].to_numpy(float)
        improvement = np.nan if np.isnan(x).any() or np.isnan(y).any() else _improvement(x, y)
        rows.append(
            {"arm_a": a, "arm_b": b, "games": len(ab), "seed_pairs": int(np.isfinite(matrix).sum())}
            | {"win_rate_a": rate.mean, "ci_low": low, "ci_high": high, "p_value": rate.p_value()}
            | {"se": rate.se, "df": rate.df, "return_a": float(ab["return"].mean()), "p_improvement": improvement}
        )
    columns = ["arm_a", "arm_b", "games", "seed_pairs", "win_rate_a", "ci_low", "ci_high", "p_value", "p_holm"]
    columns += ["detectable", "df", "return_a", "p_improvement", "verdict"]
    if not rows:
        return pd.DataFrame(columns=columns)
    table = pd.DataFrame(rows)
    table["p_holm"] = holm(table["p_value"])
    table["detectable"] = [detectable(se, df, len(table)) for se, df in zip(table["se"], table["df"])]
    table["verdict"] = [verdict(r.arm_a, r.arm_b, r.win_rate_a, r.p_holm) for r in table.itertuples(index=False)]
    return table[columns]


def _improvement(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's probability of improvement of ratings ``x`` over ``y`` (one task)."""
    return float(metrics.probability_of_improvement(x[:, None], y[:, None]))


def verdict(a: str, b: str, win_rate: float, p_holm: float) -> str:
    """ "A beats B" when the Holm-corrected test of A's win rate against one half rejects at ``ALPHA`` and the
    rate is above one half, the reverse below; else no detectable difference.

    :param a: the first arm's name
    :param b: the second arm's name
    :param win_rate: A's win rate over B, in [0, 1]
    :param p_holm: the Holm-corrected p value of that win rate against one half; NaN: no test (no difference)
    """
    if not np.isfinite(p_holm) or p_holm >= ALPHA:
        return NO_DIFFERENCE
    return f"{a} beats {b}" if win_rate > 0.5 else f"{b} beats {a}"


def sessions_table(results: pd.DataFrame, players: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
    """Seed 004's Table 2 layout at seed level: at each session (checkpoint k of both arms), A's return in its games
    against B, outliers clipped to the 5th-95th percentile of the session's games as seed 004 does; the mean over
    seed pairs with its 95% interval over both arms' seeds (:func:`crossed_mean`), and the games' spread.

    :param results: from :func:`pair_results`
    :param players: from :func:`learning_players`
    :param a: the arm whose returns are read
    :param b: the arm it plays; only games with both at the same session count
    :return: one row per session, numbered from 1
    """
    games = _between(results, players)
    same = games[(games["arm"] == a) & (games["opp_arm"] == b) & (games["session"] == games["opp_session"])]
    rows = []
    for session, part in same.groupby("session"):
        part = part.assign(clipped=clip_outliers(part["return"].to_numpy(float)))
        matrix = part.pivot_table(index="seed", columns="opp_seed", values="clipped", aggfunc="mean").to_numpy(float)
        mean = crossed_mean(matrix)
        low, high = mean.interval()
        rows.append(
            {"session": int(session) + 1, "step": int(part["checkpoint_step"].max()), "games": len(part)}
            | {"seed_pairs": int(np.isfinite(matrix).sum()), "mean": mean.mean, "ci_low": low, "ci_high": high}
            | {
                "std_games": float(part["clipped"].std(ddof=1)),
                "min": part["clipped"].min(),
                "max": part["clipped"].max(),
            }
        )
    return pd.DataFrame(rows)
