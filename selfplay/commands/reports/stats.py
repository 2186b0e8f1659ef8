"""Summary statistics of seed 004's inference tables: clipped CIs, effect sizes, trend fits."""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Callable

import numpy as np
import pandas as pd
from scipy import optimize, stats

CLIP_PERCENTILES = (5.0, 95.0)  # seed 004 clips outliers to the 5th-95th percentile before its statistics
CONFIDENCE = 0.95


def clip_outliers(values: np.ndarray, percentiles: tuple[float, float] = CLIP_PERCENTILES) -> np.ndarray:
    """``values`` winsorised to their percentiles: outliers are set to the bounds, none dropped.

    :param values: 1-D numbers, finite (a NaN makes every bound, so every value, NaN)
    :param percentiles: (low, high) bounds in percent, 0-100; default the 5th and 95th (seed 004)
    """
    values = np.asarray(values, dtype=float)
    low, high = np.percentile(values, percentiles)
    return np.clip(values, low, high)


def clipped_summary(values: np.ndarray, percentiles: tuple[float, float] = CLIP_PERCENTILES) -> dict[str, float]:
    """n, mean, std, min, max, range and the t-based 95% CI of the mean, after :func:`clip_outliers`.

    :param values: 1-D numbers; non-finite ones are dropped before clipping
    :param percentiles: (low, high) clipping bounds in percent, 0-100
    :return: the statistics by name; NaN where undefined (n 0; std and the CI for n 1)
    """
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    n = len(values)
    if n == 0:
        return dict.fromkeys(("n", "mean", "std", "min", "max", "range", "ci_low", "ci_high"), np.nan) | {"n": 0}
    v = clip_outliers(values, percentiles)
    mean, std = float(v.mean()), float(v.std(ddof=1)) if n > 1 else np.nan
    half = stats.t.ppf(0.5 + CONFIDENCE / 2, n - 1) * std / np.sqrt(n) if n > 1 else np.nan
    return {
        "n": n,
        "mean": mean,
        "std": std,
        "min": float(v.min()),
        "max": float(v.max()),
        "range": float(v.max() - v.min()),
        "ci_low": mean - half,
        "ci_high": mean + half,
    }


def win_rate(wins: int, n: int) -> dict[str, float]:
    """Share of ``n`` games won with its Wilson score 95% interval (scipy's ``binomtest``).

    :param wins: games won, 0 to ``n`` (a draw is not a win)
    :param n: games played; 0 gives NaN everywhere
    :return: ``rate``, ``ci_low``, ``ci_high``, shares in [0, 1]
    """
    if n == 0:
        return {"rate": np.nan, "ci_low": np.nan, "ci_high": np.nan}
    ci = stats.binomtest(int(wins), int(n)).proportion_ci(CONFIDENCE, method="wilson")
    return {"rate": wins / n, "ci_low": float(ci.low), "ci_high": float(ci.high)}


def trend(x: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """Least-squares slope of ``y`` over ``x`` with its t-based 95% interval (NaN with fewer than 3 distinct x).

    :param x: 1-D predictor, e.g. checkpoint steps (the slope is per unit of ``x``)
    :param y: 1-D response of the same length, e.g. episode returns
    :return: ``slope``, ``ci_low``, ``ci_high`` and the ``p_value`` of a zero slope
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(np.unique(x)) < 3:
        return {"slope": np.nan, "ci_low": np.nan, "ci_high": np.nan, "p_value": np.nan}
    fit = stats.linregress(x, y)
    half = stats.t.ppf(0.5 + CONFIDENCE / 2, len(x) - 2) * fit.stderr
    return {
        "slope": float(fit.slope),
        "ci_low": float(fit.slope - half),
        "ci_high": float(fit.slope + half),
        "p_value": float(fit.pvalue),
    }


def cohens_d(a: np.ndarray, b: np.ndarray) -> float:
    """Standardised mean difference (mean(a) - mean(b)) / pooled std (ddof 1).

    :param a: 1-D sample of the first group; non-finite values are dropped
    :param b: 1-D sample of the second group; non-finite values are dropped
    :return: the effect size; NaN when a group has fewer than 2 values or both have no spread
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    na, nb = len(a), len(b)
    if na < 2 or nb < 2:
        return np.nan
    pooled = np.sqrt(((na - 1) * a.var(ddof=1) + (nb - 1) * b.var(ddof=1)) / (na + nb - 2))
    return float((a.mean() - b.mean()) / pooled) if pooled > 0 else np.nan


def compare_groups(table: pd.DataFrame, metrics: list[str], by: str = "session", group: str = "group") -> pd.DataFrame:
    """For every ``by`` value, metric and pair of groups: both means, Cohen's d and Welch's t-test.

    ``table`` has one row per observation (e.g. per episode); the result is long:
    ``[by, metric, group_a, group_b, mean_a, mean_b, n_a, n_b, cohens_d, welch_t, p_value]``.

    :param table: one row per observation, with the ``by``, ``group`` and ``metrics`` columns
    :param metrics: numeric columns of ``table`` to compare (NaN values are dropped)
    :param by: the column the comparison is repeated per value of, e.g. the checkpoint index
    :param group: the column naming each row's group; every pair of its values is compared, in sorted order
    """
    rows = []
    names = sorted(table[group].unique())
    for key, d in table.groupby(by):
        for metric in metrics:
            for ga, gb in itertools.combinations(names, 2):
                a = d.loc[d[group] == ga, metric].dropna().to_numpy(float)
                b = d.loc[d[group] == gb, metric].dropna().to_numpy(float)
                t, p = (np.nan, np.nan)
                if len(a) >= 2 and len(b) >= 2 and (a.std() > 0 or b.std() > 0):
                    t, p = stats.ttest_ind(a, b, equal_var=False)
                rows.append(
                    {
                        by: key,
                        "metric": metric,
                        "group_a": ga,
                        "group_b": gb,
                        "mean_a": a.mean() if len(a) else np.nan,
                        "mean_b": b.mean() if len(b) else np.nan,
                        "n_a": len(a),
                        "n_b": len(b),
                        "cohens_d": cohens_d(a, b),
                        "welch_t": float(t),
                        "p_value": float(p),
                    }
                )
    return pd.DataFrame(rows)


def _models() -> dict[str, tuple[Callable, int, Callable[[np.ndarray, np.ndarray], list[float]]]]:
    """name -> (f(x, *params), number of params, initial guess from data)."""
    return {
        "linear": (lambda x, a, b: a + b * x, 2, lambda x, y: [y.mean(), 0.0]),
        "quadratic": (lambda x, a, b, c: a + b * x + c * x**2, 3, lambda x, y: [y.mean(), 0.0, 0.0]),
        "cubic": (lambda x, a, b, c, d: a + b * x + c * x**2 + d * x**3, 4, lambda x, y: [y.mean(), 0, 0, 0]),
        "exponential": (lambda x, a, b, c: a * np.exp(b * x) + c, 3, lambda x, y: [np.ptp(y) or 1.0, 1.0, y.min()]),
        "logarithmic": (lambda x, a, b: a + b * np.log1p(x), 2, lambda x, y: [y.mean(), 0.0]),
        "power": (lambda x, a, b, c: a * (1 + x) ** b + c, 3, lambda x, y: [np.ptp(y) or 1.0, 1.0, y.min()]),
    }


FIT_MODELS = tuple(_models())


def fit_curves(x: np.ndarray, y: np.ndarray) -> pd.DataFrame:
    """Least-squares fits of ``y`` over ``x`` (seed 004, Fig. 3 A2), one row per model.

    ``x`` is rescaled to [0, 1] (x / max x) before fitting, so parameters refer
    to that scale. Columns: model, params (list), r2, aic (Gaussian:
    ``n ln(RSS/n) + 2k``, NaN unless n > k), rss, n, k. A model with as
    many parameters as points interpolates (r2 = 1); one that does not
    converge, or data without variance, gets NaN r2.

    :param x: 1-D predictor, e.g. checkpoint steps; non-finite pairs are dropped
    :param y: 1-D response of the same length, e.g. mean returns
    :return: the fits of :data:`FIT_MODELS`, plus column ``x_scale`` (the divisor of ``x``, for
        :func:`predict_curve`)
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    scale = x.max() if len(x) and x.max() > 0 else 1.0
    xs = x / scale
    tss = float(((y - y.mean()) ** 2).sum())
    rows = []
    for name, (f, k, guess) in _models().items():
        row = {
            "model": name,
            "params": None,
            "r2": np.nan,
            "aic": np.nan,
            "rss": np.nan,
            "n": len(x),
            "k": k,
            "x_scale": scale,
        }
        if len(x) >= k:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    params, _ = optimize.curve_fit(f, xs, y, p0=guess(xs, y), maxfev=20000)
                rss = float(((f(xs, *params) - y) ** 2).sum())
                if np.isfinite(rss):
                    n = len(x)
                    row |= {
                        "params": [float(p) for p in params],
                        "rss": rss,
                        "r2": 1 - rss / tss if tss > 0 else np.nan,
                        "aic": n * np.log(max(rss, 1e-300) / n) + 2 * k if n > k else np.nan,
                    }
            except (RuntimeError, ValueError, optimize.OptimizeWarning):
                pass
        rows.append(row)
    return pd.DataFrame(rows)


def predict_curve(model: str, params: list[float], x: np.ndarray, x_scale: float) -> np.ndarray:
    """Values of a fitted :func:`fit_curves` model at ``x`` (original units).

    :param model: a name of :data:`FIT_MODELS`, a row's ``model``
    :param params: that row's ``params`` (fitted on the rescaled ``x``)
    :param x: where to evaluate, in the original units of ``x``
    :param x_scale: that row's ``x_scale``
    """
    f = _models()[model][0]
    return f(np.asarray(x, float) / x_scale, *params)
