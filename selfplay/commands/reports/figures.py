"""The report's figures: each function draws one tidy table into a PNG and returns its path."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from selfplay.atomic import write_atomic  # noqa: E402
from selfplay.commands.reports import skills  # noqa: E402
from selfplay.commands.reports.stats import FIT_MODELS, clipped_summary, predict_curve  # noqa: E402
from tournaments.ratings import headline_rating  # noqa: E402
from tournaments.score_matrix import plot_score_matrix  # noqa: E402

DPI = 110
TIMELINE_GAMES = 4  # games drawn per contender in the skill timelines
FIT_STYLES = ("-", "--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (8, 2)))  # one line style per trend model


def _save(fig, path: Path, tight: bool = True) -> Path:
    if tight:
        fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=DPI))
    plt.close(fig)
    return Path(path)


def _colours(names) -> dict[str, str]:
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return {n: cycle[i % len(cycle)] for i, n in enumerate(sorted(set(names)))}


def training_curves(curves: pd.DataFrame, boundaries: pd.DataFrame, path: Path) -> Path:
    """Smoothed episode reward and approx KL over env steps, one line per (run, policy); phase starts dashed.

    :param curves: from :func:`~selfplay.commands.reports.training.training_curves`
    :param boundaries: from :func:`~selfplay.commands.reports.training.phase_boundaries`: a dotted line at each
        ``env_steps``
    :param path: the PNG to write
    """
    metrics = [m for m in ("episode_reward", "approx_kl") if m in set(curves["metric"])]
    fig, axes = plt.subplots(len(metrics), 1, figsize=(9, 3.2 * len(metrics)), squeeze=False)
    lines = sorted({(r, p) for r, p in zip(curves["run"], curves["policy"])})
    colours = _colours([f"{r}: {p}" for r, p in lines])  # one colour per line, so every legend entry is findable
    styles = ["-", "--", "-.", ":"]
    for ax, metric in zip(axes[:, 0], metrics):
        d = curves[curves["metric"] == metric]
        for (run, policy), c in d.groupby(["run", "policy"]):
            # teammates share their team's reward, so their curves coincide: a run's later policies are drawn
            # thinner and dashed on top of its earlier ones, so every line stays visible
            k = sorted(d[d["run"] == run]["policy"].unique()).index(policy)
            ax.plot(
                c["env_steps"],
                c["smoothed"],
                ls=styles[k % 4],
                color=colours[f"{run}: {policy}"],
                lw=2.6 - 0.5 * min(k, 3),
                label=f"{run}: {policy}",
            )
        for _, b in boundaries.iterrows():
            ax.axvline(b["env_steps"], color="grey", ls=":", lw=0.8)
        ax.set_ylabel(metric.replace("_", " "))
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=2)
    return _save(fig, path)


def inference_rewards(summary: pd.DataFrame, fits: pd.DataFrame, path: Path) -> Path:
    """Seed 004 Fig. 3: mean net reward per session and group with 95% CIs, and the trend fits.

    :param summary: one row per (session, group): checkpoint_step, mean, ci_low, ci_high (clipped summaries)
    :param fits: :func:`~selfplay.commands.reports.stats.fit_curves` rows with a ``group`` column; empty: no fits
        drawn
    :param path: the PNG to write
    """
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.8))
    groups = sorted(summary["group"].unique())
    colours = _colours(groups)
    width = 0.8 / max(len(groups), 1)
    for k, g in enumerate(groups):
        d = summary[summary["group"] == g]
        err = np.vstack([d["mean"] - d["ci_low"], d["ci_high"] - d["mean"]])
        ax1.bar(
            d["session"] + (k - (len(groups) - 1) / 2) * width,
            d["mean"],
            width,
            yerr=err,
            capsize=3,
            color=colours[g],
            label=g,
        )
        ax2.plot(d["checkpoint_step"], d["mean"], "o", color=colours[g])
        for _, f in fits[(fits["group"] == g) & fits["params"].notna()].iterrows():
            xs = np.linspace(0, d["checkpoint_step"].max(), 100)
            style = FIT_STYLES[FIT_MODELS.index(f["model"])]
            ax2.plot(
                xs,
                predict_curve(f["model"], f["params"], xs, f["x_scale"]),
                lw=0.9,
                ls=style,
                color=colours[g],
                alpha=0.7,
                label=f"{g} {f['model']} R²={f['r2']:.2f}",
            )
    ax1.set_xlabel("inference session (checkpoint index)")
    ax1.set_ylabel("net episode reward (clipped 5-95%)")
    ax1.legend(fontsize=8)
    ax2.set_xlabel("checkpoint env steps")
    ax2.set_ylabel("mean net reward")
    if ax2.get_legend_handles_labels()[0]:
        ax2.legend(fontsize=6, ncol=2)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    return _save(fig, path)


def metric_by_session(table: pd.DataFrame, metrics: list[str], path: Path, log: tuple[str, ...] = ()) -> Path:
    """One panel per metric: per-episode means per session and group, with 95% CI bars (seed 004 Fig. 6).

    :param table: one row per episode, with ``session``, ``group`` and the ``metrics`` columns (means and CIs are
        after clipping to the 5th-95th percentile)
    :param metrics: the columns to draw, one panel each
    :param path: the PNG to write
    :param log: the metrics drawn on a log scale
    """
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.3 * len(metrics), 3.2), squeeze=False)
    colours = _colours(table["group"])
    for ax, metric in zip(axes[0], metrics):
        for k, (g, d) in enumerate(table.groupby("group")):
            s = pd.DataFrame(
                [clipped_summary(x[metric].to_numpy()) | {"session": sess} for sess, x in d.groupby("session")]
            )
            ax.errorbar(
                s["session"] + 0.08 * k,
                s["mean"],
                yerr=[s["mean"] - s["ci_low"], s["ci_high"] - s["mean"]],
                fmt="o-",
                color=colours[g],
                capsize=3,
                label=g,
            )
        if metric in log:
            ax.set_yscale("log")
        ax.set_title(metric.replace("_", " "), fontsize=9)
        ax.set_xlabel("session")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    return _save(fig, path)


def action_histograms(actions: pd.DataFrame, path: Path, names: Callable[[str], list[str]]) -> Path:
    """Share of each action per role and group at the last session (seed 004 Fig. 5 C-D).

    :param actions: from :func:`~selfplay.commands.reports.lander.behaviour.action_distribution`
    :param path: the PNG to write
    :param names: role -> the names of its discrete actions, by action index
    """
    last = actions[actions["session"] == actions["session"].max()]
    roles = sorted(last["role"].unique())
    fig, axes = plt.subplots(1, len(roles), figsize=(4.5 * len(roles), 3.2), squeeze=False)
    colours = _colours(last["group"])
    groups = sorted(last["group"].unique())
    for ax, rl in zip(axes[0], roles):
        labels = names(rl)
        width = 0.8 / len(groups)
        for k, g in enumerate(groups):
            d = last[(last["role"] == rl) & (last["group"] == g)].set_index("action")["share"]
            shares = [float(d.get(a, 0.0)) for a in range(len(labels))]
            ax.bar(
                np.arange(len(labels)) + (k - (len(groups) - 1) / 2) * width, shares, width, color=colours[g], label=g
            )
        ax.set_xticks(range(len(labels)), labels, fontsize=8)
        ax.set_title(f"{rl} actions", fontsize=9)
        ax.set_ylabel("share of steps")
    axes[0, 0].legend(fontsize=7)
    return _save(fig, path)


def position_heatmaps(positions: pd.DataFrame, path: Path) -> Path:
    """Position densities per (session, group) row and role column (seed 004 Fig. 8).

    :param positions: from :func:`~selfplay.commands.reports.lander.behaviour.positions`
    :param path: the PNG to write
    """
    keys = sorted({(s, g) for s, g in zip(positions["session"], positions["group"])})
    roles = sorted(positions["role"].unique())
    fig, axes = plt.subplots(len(keys), len(roles), figsize=(3.6 * len(roles), 2.6 * len(keys)), squeeze=False)
    vmax = positions["density"].max() or 1.0
    for i, (s, g) in enumerate(keys):
        for j, rl in enumerate(roles):
            d = positions[(positions["session"] == s) & (positions["group"] == g) & (positions["role"] == rl)]
            xs, ys = np.unique(d["x"]), np.unique(d["y"])
            grid = d.pivot_table(index="y", columns="x", values="density").reindex(index=ys, columns=xs).to_numpy()
            ax = axes[i, j]
            ax.imshow(
                grid,
                origin="lower",
                extent=(-1, 1, -0.5, 1.7),
                aspect="auto",
                cmap="inferno",
                norm=matplotlib.colors.PowerNorm(0.4, vmin=0, vmax=vmax),
            )  # paths show beside resting spots
            ax.plot([0], [0], "c+", ms=8)
            ax.set_title(f"session {s}, {g}: {rl}", fontsize=8)
            ax.set_xlabel("x (normalised, pad at 0)", fontsize=7)
            ax.set_ylabel("y (normalised)", fontsize=7)
    fig.tight_layout()
    image = matplotlib.cm.ScalarMappable(norm=matplotlib.colors.PowerNorm(0.4, vmin=0, vmax=vmax), cmap="inferno")
    fig.colorbar(image, ax=axes.ravel().tolist(), label="share of steps per cell", shrink=0.8)
    return _save(fig, path, tight=False)


def tsne_maps(tsne: pd.DataFrame, labels: dict[str, str], path: Path) -> Path:
    """t-SNE of latents per contender (rows) and tactical label (columns), label-true points highlighted.

    :param tsne: from :func:`~selfplay.commands.reports.lander.representations.tsne_embedding`
    :param labels: label column -> the role whose points it is read on
        (:data:`~selfplay.commands.reports.lander.representations.LABELS`)
    :param path: the PNG to write
    """
    groups = sorted(tsne["contender"].unique())
    fig, axes = plt.subplots(len(groups), len(labels), figsize=(3.4 * len(labels), 3.0 * len(groups)), squeeze=False)
    for i, g in enumerate(groups):
        for j, (label, rl) in enumerate(labels.items()):
            ax = axes[i, j]
            d = tsne[(tsne["contender"] == g) & (tsne["role"] == rl)]
            on = d[label].astype(bool)
            ax.set_xticks([])
            ax.set_yticks([])
            if not 0 < on.sum() < len(d):  # nothing to separate: no panel, say why
                ax.axis("off")
                ax.text(
                    0.5,
                    0.5,
                    f"{g} {rl}:\n{label.replace('_', ' ')}\n{'never' if on.sum() == 0 else 'always'} "
                    f"true in {len(d)} points",
                    ha="center",
                    va="center",
                    fontsize=7,
                    transform=ax.transAxes,
                )
                continue
            ax.scatter(d.loc[~on, "tsne_x"], d.loc[~on, "tsne_y"], s=2, c="lightgrey")
            ax.scatter(d.loc[on, "tsne_x"], d.loc[on, "tsne_y"], s=3, c="crimson")
            ax.set_title(f"{g} {rl}: {label.replace('_', ' ')}\ntrue at {int(on.sum())} of {len(d)} points", fontsize=7)
    return _save(fig, path)


def neuron_densities(records: pd.DataFrame, neurons: pd.DataFrame, labels: pd.DataFrame, path: Path) -> Path:
    """Activation histograms of each label's most selective neuron, label true vs false (seed 004 Fig. 9 C-D).

    :param records: the records with latents the neurons were chosen on
    :param neurons: from :func:`~selfplay.commands.reports.lander.representations.selective_neurons`; rows
        without a neuron (-1) get no panel
    :param labels: :func:`~selfplay.commands.reports.lander.representations.tactical_labels` of ``records``, same
        index
    :param path: the PNG to write
    """
    rows = neurons[neurons["neuron"] >= 0]
    n = max(len(rows), 1)
    cols = min(n, 3)
    fig, axes = plt.subplots(int(np.ceil(n / cols)), cols, figsize=(3.6 * cols, 2.8 * np.ceil(n / cols)), squeeze=False)
    for ax, (_, r) in zip(axes.ravel(), rows.iterrows()):
        part = records[(records["contender"] == r["contender"]) & (records["role"] == r["role"])]
        z = part[f"z_{r['neuron']}"].to_numpy()
        on = labels.loc[part.index, r["label"]].to_numpy()
        bins = np.linspace(z.min(), z.max() + 1e-6, 30)
        ax.hist(z[~on], bins=bins, density=True, alpha=0.5, label="false")
        ax.hist(z[on], bins=bins, density=True, alpha=0.5, label="true")
        higher = "higher" if r["auc"] > 0.5 else "lower"
        ax.set_title(
            f"{r['contender']}: z_{r['neuron']} for {r['label'].replace('_', ' ')}\nAUC {r['auc']:.2f} "
            f"({higher} when true; |AUC-0.5| = {abs(r['auc'] - 0.5):.2f})",
            fontsize=7,
        )
    for ax in axes.ravel()[len(rows) :]:
        ax.axis("off")
    if len(rows):
        axes[0, 0].legend(fontsize=7)
    return _save(fig, path)


def grouped_bars(
    table: pd.DataFrame, x: str, hue: str, value: str, facet: str, path: Path, ylabel: str, reference: str | None = None
) -> Path:
    """Bars of ``value`` over ``x`` coloured by ``hue``, one panel per ``facet`` (probes, CPD); ``reference``
    (e.g. a probe's base rate) is drawn as a black line across each bar.

    :param table: long table with the ``x``, ``hue``, ``value`` and ``facet`` columns (and ``reference``)
    :param x: column of the bar positions, in order of first appearance
    :param hue: column of the bar colours, side by side at each ``x``
    :param value: column of the bar heights
    :param facet: column of the panels, one per value
    :param path: the PNG to write
    :param ylabel: the y axis label
    :param reference: column of a reference value per bar; None: no lines
    """
    facets = sorted(table[facet].unique())
    fig, axes = plt.subplots(1, len(facets), figsize=(4.2 * len(facets), 3.3), squeeze=False)
    colours = _colours(table[hue])
    for ax, f in zip(axes[0], facets):
        d = table[table[facet] == f]
        xs = list(dict.fromkeys(d[x]))
        hues = sorted(d[hue].unique())
        width = 0.8 / len(hues)
        for k, h in enumerate(hues):
            v = d[d[hue] == h].set_index(x)[value]
            at = np.arange(len(xs)) + (k - (len(hues) - 1) / 2) * width
            ax.bar(at, [v.get(i, np.nan) for i in xs], width, color=colours[h], label=h)
            if reference is not None:
                ref = d[d[hue] == h].set_index(x)[reference]
                ax.hlines([ref.get(i, np.nan) for i in xs], at - width / 2, at + width / 2, colors="black", lw=1.5)
        ax.set_xticks(range(len(xs)), [str(i).replace("_", " ") for i in xs], rotation=20, ha="right", fontsize=7)
        ax.set_title(str(f).replace("_", " "), fontsize=8)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, axis="y")
    # every hue, whichever panel has it
    handles: list[matplotlib.artist.Artist] = [matplotlib.patches.Patch(color=c, label=h) for h, c in colours.items()]
    if reference is not None:
        handles.append(matplotlib.lines.Line2D([], [], color="black", lw=1.5, label=reference.replace("_", " ")))
    axes[0, -1].legend(handles=handles, fontsize=7, loc="lower right")
    return _save(fig, path)


def ratings_intervals(ratings: pd.DataFrame, path: Path) -> Path:
    """Bradley-Terry rating of every player with its bootstrap 95% interval (Elo if BT is missing).

    :param ratings: the tournament's ratings, one row per player (player, paradigm, bt or elo, ci_low, ci_high)
    :param path: the PNG to write
    """
    key = headline_rating(ratings)
    r = ratings.sort_values(key)
    fig, ax = plt.subplots(figsize=(7, 0.35 * len(r) + 1.2))
    colours = _colours(r["paradigm"])
    y = np.arange(len(r))
    if key == "bt" and r["ci_low"].notna().any():
        ax.errorbar(r[key], y, xerr=[r[key] - r["ci_low"], r["ci_high"] - r[key]], fmt="none", ecolor="grey", capsize=3)
    for paradigm in sorted(set(r["paradigm"])):
        on = (r["paradigm"] == paradigm).to_numpy()
        ax.scatter(r[key][on], y[on], color=colours[paradigm], zorder=3, label=paradigm)
    ax.legend(fontsize=7, title="paradigm", title_fontsize=7, loc="lower right")
    ax.set_yticks(y, r["player"], fontsize=7)
    ax.set_xlabel("Bradley-Terry rating (Elo scale, 95% bootstrap CI)" if key == "bt" else "Elo")
    ax.grid(alpha=0.3, axis="x")
    return _save(fig, path)


def seed_curves(curves: pd.DataFrame, path: Path, ylabel: str) -> Path:
    """Per arm, the median over seeds at each checkpoint with the interquartile range shaded.

    :param curves: from :func:`~selfplay.commands.reports.seeds.curves`
    :param path: the PNG to write
    :param ylabel: the y axis label, the metric's name
    """
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    colours = _colours(curves["arm"])
    for arm, d in curves.groupby("arm"):
        d = d.sort_values("step")
        ax.plot(d["step"], d["median"], marker="o", color=colours[arm], label=f"{arm} ({int(d['seeds'].max())} seeds)")
        ax.fill_between(d["step"], d["q25"], d["q75"], color=colours[arm], alpha=0.2)
    ax.set_xlabel("env steps of training (checkpoint; a run started from another counts that run's)")
    ax.set_ylabel(ylabel)
    ax.set_title("median over seeds, interquartile range shaded", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def exploitability_curves(curves: pd.DataFrame, target: str, path: Path) -> Path:
    """Each best-response learner's score against the frozen ``target`` over its training, with Wilson's 95%
    interval shaded; parity (0.5: the target not exploited) dashed.

    :param curves: :mod:`selfplay.commands.exploit`'s curve rows: ``seed``, ``step``, ``score``, ``score_low``,
        ``score_high``, ``games``
    :param target: the exploited player's id, for the title
    :param path: the PNG to write
    """
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    colours = _colours(curves["seed"])
    for seed, d in curves.groupby("seed"):
        d = d.sort_values("step")
        ax.plot(d["step"], d["score"], marker="o", color=colours[seed], label=f"learner, seed {seed}")
        ax.fill_between(d["step"], d["score_low"], d["score_high"], color=colours[seed], alpha=0.15)
    ax.axhline(0.5, color="black", ls="--", lw=1, label="parity (not exploited)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("env steps of the learner's training")
    ax.set_ylabel(f"score against the target ({int(curves['games'].max())} games)")
    ax.set_title(f"best responses to {target}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def arm_intervals(summary: pd.DataFrame, final: pd.DataFrame, metric: str, path: Path, xlabel: str) -> Path:
    """Per arm, each seed's final score (dots) and the mean with its t 95% interval over seeds (bar).

    :param summary: from :func:`~selfplay.commands.reports.seeds.arm_summary`, best first (drawn at the top)
    :param final: from :func:`~selfplay.commands.reports.seeds.final_scores`
    :param metric: the score column of ``final``, ``bt`` or ``elo``
    :param path: the PNG to write
    :param xlabel: the x axis label, the metric's name
    """
    s = summary.iloc[::-1].reset_index(drop=True)
    fig, ax = plt.subplots(figsize=(6.4, 0.55 * len(s) + 1.4))
    colours = _colours(s["arm"])
    for y, row in s.iterrows():
        c = colours[row["arm"]]
        if np.isfinite(row["ci_low"]):
            ax.plot([row["ci_low"], row["ci_high"]], [y, y], color=c, lw=6, alpha=0.35, solid_capstyle="butt")
        ax.plot([row["mean"]], [y], marker="|", color=c, ms=18, mew=2.5)
        seeds = final[final["arm"] == row["arm"]][metric]
        ax.scatter(seeds, np.full(len(seeds), y), color=c, s=18, zorder=3, edgecolor="black", linewidth=0.4)
    ax.set_yticks(range(len(s)), s["arm"])
    ax.set_xlabel(xlabel)
    ax.set_title("mean over seeds (|), its t 95% interval (bar), each seed (dots)", fontsize=9)
    ax.grid(alpha=0.3, axis="x")
    return _save(fig, path)


def win_matrix(h2h: pd.DataFrame, path: Path) -> Path:
    """Head-to-head win rate of the row arm over the column arm (the mean over seed pairs).

    :param h2h: from :func:`~selfplay.commands.reports.seeds.head_to_head`; the mirrored cell (B over A) is
        1 - ``win_rate_a``
    :param path: the PNG to write
    """
    arms = list(dict.fromkeys([*h2h["arm_a"], *h2h["arm_b"]]))
    m = pd.DataFrame(np.nan, index=arms, columns=arms)
    for row in h2h.itertuples(index=False):
        m.loc[row.arm_a, row.arm_b], m.loc[row.arm_b, row.arm_a] = row.win_rate_a, 1 - row.win_rate_a
    return plot_score_matrix(m, path, "win rate of the row arm, final checkpoints", xlabel="opponent arm")


def skill_timelines(records: pd.DataFrame, path: Path, step_seconds: float, games: int = TIMELINE_GAMES) -> Path:
    """Seed 001's Fig. 6 middle panel: for the first ``games`` games of each contender, one bar per role it plays
    with a skill policy, coloured by the skill in force at each step; the PNG ``path``.

    :param records: records table with skills (:func:`~selfplay.commands.reports.skills.skill_rows` not empty)
    :param path: the PNG to write
    :param step_seconds: seconds of game time per env step (the x axis)
    :param games: games drawn per contender
    """
    mine = skills.skill_rows(records)
    n_skills = int(mine["skill"].max()) + 1
    colours = plt.get_cmap("tab10")
    bars = []
    for contender, part in mine.groupby("contender"):
        for episode in sorted(part["episode"].unique())[:games]:
            for role, steps in part[part["episode"] == episode].groupby("role"):  # the side plays both colours
                bars.append((f"{contender}, game {episode}: {role}", steps.sort_values("t")))
    fig, ax = plt.subplots(figsize=(9, 0.32 * len(bars) + 1.4))
    for row, (_, steps) in enumerate(bars):
        t, skill = steps["t"].to_numpy(), steps["skill"].to_numpy()
        cuts = np.flatnonzero(np.diff(skill)) + 1
        for start, end in zip([0, *cuts], [*cuts, len(t)]):
            span = (t[start] * step_seconds, (t[end - 1] + 1 - t[start]) * step_seconds)
            ax.broken_barh([span], (row - 0.4, 0.8), color=colours(skill[start] % 10))
    ax.set_yticks(range(len(bars)), [label for label, _ in bars], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("game time (s)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=colours(z % 10)) for z in range(n_skills)]
    labels = [f"skill {z}" for z in range(n_skills)]
    ax.legend(handles, labels, ncol=n_skills, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    ax.set_title("Skill in force per role and step (seed 001, Fig. 6)")
    return _save(fig, path)
