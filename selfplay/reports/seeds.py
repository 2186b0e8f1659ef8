"""Comparisons of training configs with the training seed as the unit: pure functions over tidy tables.

A run (one arm, one seed) is scored by its learning sides' ratings in one
tournament over every run; an arm is summarised over its seeds by the
interquartile mean (IQM) with a stratified bootstrap 95% interval, the median
and the interquartile range, and two arms are compared head to head by the
share of games the first wins, averaged over every pair of their seeds, and
by the probability of improvement, P(a seed of A rates above a seed of B)
(Agarwal et al. 2021, "Deep RL at the Edge of the Statistical Precipice").

The IQM and the probability of improvement are rliable's own metrics. The
intervals resample the seeds with scipy's bootstrap, one stratum per arm:
rliable's own bootstrap classes are written against arch's API before 8.0,
and arch before 8.0 does not import under pandas 3.
"""

from __future__ import annotations

import itertools
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from rliable import metrics
from scipy import stats

from selfplay.reports.stats import CONFIDENCE, clipped_summary
from tournaments.ratings import finishes, pair_score

NO_DIFFERENCE = "no detectable difference at this budget"


def learning_players(ratings: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """The rated players that are ``runs``' learning sides: ratings rows with the run's arm and seed, and the
    checkpoint's ``session`` (0 for the run's first checkpoint, 1 for the next, ...).

    ``runs``: one row per (arm, seed, run, side) judged, and optionally the run's ``offset``: env steps trained
    before its step 0 (by the run it started from), added to ``step``, the checkpoint's place in training.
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
    """One row per (arm, seed, session): its learning sides' mean ratings and win rate."""
    keep = [c for c in ("bt", "elo", "win_rate") if c in players]
    grouped = players.groupby(["arm", "seed", "session"], sort=True)
    out = grouped[keep].mean().join(grouped["step"].max())
    return out.reset_index()


def final_scores(scores: pd.DataFrame) -> pd.DataFrame:
    """Each run's row at its last session."""
    last = scores.groupby(["arm", "seed"])["session"].transform("max")
    return scores[scores["session"] == last].reset_index(drop=True)


def bootstrap_interval(samples: list[np.ndarray], statistic, reps: int, seed: int) -> tuple[float, float]:
    """The percentile 95% interval of ``statistic(*samples)`` with every sample resampled on its own (one
    stratum each: the seeds of one arm); NaN when a sample has fewer than 2 values or all resamples agree."""
    if any(len(s) < 2 for s in samples):
        return np.nan, np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # degenerate resamples (every seed alike) come back as NaN
        res = stats.bootstrap(
            tuple(samples),
            statistic,
            n_resamples=reps,
            paired=False,
            vectorized=False,
            confidence_level=CONFIDENCE,
            method="percentile",
            rng=np.random.default_rng(seed),
        )
    low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not np.isfinite(low):  # every resample gave the same value: the interval is that point
        low = high = float(statistic(*samples))
    return low, high


def arm_summary(final: pd.DataFrame, metric: str, reps: int, seed: int = 0) -> pd.DataFrame:
    """Per arm, over its seeds' final ``metric``: IQM with its 95% CI, median and interquartile range."""
    rows = []
    for arm, part in final.groupby("arm", sort=False):
        v = part[metric].to_numpy(float)
        iqm = float(metrics.aggregate_iqm(v[:, None]))
        low, high = bootstrap_interval([v], lambda x: metrics.aggregate_iqm(np.asarray(x)[:, None]), reps, seed)
        q25, median, q75 = np.percentile(v, [25, 50, 75])
        rows.append(
            {"arm": arm, "seeds": len(v), "iqm": iqm, "ci_low": low, "ci_high": high}
            | {"median": median, "q25": q25, "q75": q75, "min": v.min(), "max": v.max()}
        )
    return pd.DataFrame(rows).sort_values("iqm", ascending=False).reset_index(drop=True)


def curves(scores: pd.DataFrame, metric: str) -> pd.DataFrame:
    """Per arm and session: the median and interquartile range over seeds of ``metric`` (seed 003's protocol)."""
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
    (``EnvEntry.goals``; NaN without one). A race of N cars gives N * (N - 1) rows."""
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


def head_to_head(results: pd.DataFrame, players: pd.DataFrame, reps: int, seed: int = 0) -> pd.DataFrame:
    """Every pair of arms at their final checkpoints: A's win rate over B (the mean over seed pairs of A's mean
    score against that seed of B, draws counting half) with a 95% CI that resamples the seeds of both, A's mean
    return in those games, the probability of improvement of A's final rating over B's, and the verdict."""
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
        rate = float(np.nanmean(matrix))
        low, high = bootstrap_interval(
            [np.arange(matrix.shape[0]), np.arange(matrix.shape[1])], _MatrixMean(matrix), reps, seed
        )
        x, y = ratings[a].to_numpy(float), ratings[b].to_numpy(float)
        p, p_low, p_high = _improvement(x, y, reps, seed)
        rows.append(
            {"arm_a": a, "arm_b": b, "games": len(ab), "seed_pairs": int(np.isfinite(matrix).sum())}
            | {"win_rate_a": rate, "ci_low": low, "ci_high": high, "return_a": float(ab["return"].mean())}
            | {"p_improvement": p, "p_ci_low": p_low, "p_ci_high": p_high, "verdict": verdict(a, b, low, high)}
        )
    return pd.DataFrame(rows)


class _MatrixMean:
    """The mean of a seeds x seeds matrix over resampled rows and columns (a bootstrap statistic)."""

    def __init__(self, matrix: np.ndarray):
        self.matrix = matrix

    def __call__(self, rows, columns) -> float:
        return float(np.nanmean(self.matrix[np.ix_(np.asarray(rows, int), np.asarray(columns, int))]))


def _improvement(x: np.ndarray, y: np.ndarray, reps: int, seed: int) -> tuple[float, float, float]:
    """rliable's probability of improvement of ratings ``x`` over ``y`` (one task) and its 95% CI."""
    if np.isnan(x).any() or np.isnan(y).any():
        return np.nan, np.nan, np.nan

    def p(a, b) -> float:
        return float(metrics.probability_of_improvement(np.asarray(a)[:, None], np.asarray(b)[:, None]))

    return (p(x, y), *bootstrap_interval([x, y], p, reps, seed))


def verdict(a: str, b: str, ci_low: float, ci_high: float) -> str:
    """ "A beats B" when the whole interval of A's win rate over B lies above one half, the reverse below."""
    if ci_low > 0.5:
        return f"{a} beats {b}"
    if ci_high < 0.5:
        return f"{b} beats {a}"
    return NO_DIFFERENCE


def sessions_table(results: pd.DataFrame, players: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
    """Seed 004's Table 2 layout: at each session (checkpoint k of both arms), A's return in its games against
    B, after clipping outliers to the 5th-95th percentile: n, mean, std, range and the 95% CI of the mean."""
    games = _between(results, players)
    same = games[(games["arm"] == a) & (games["opp_arm"] == b) & (games["session"] == games["opp_session"])]
    rows = []
    for session, part in same.groupby("session"):
        step = int(part["checkpoint_step"].max())
        rows.append({"session": int(session) + 1, "step": step} | clipped_summary(part["return"].to_numpy(float)))
    return pd.DataFrame(rows)
