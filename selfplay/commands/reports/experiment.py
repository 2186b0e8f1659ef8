"""An experiment's report: the arms compared over training seeds, from the experiment's tournament.

``OUT/report/report.md`` and ``report.html``, ``tables/*.csv`` and
``figures/*.png``. The statistics are :mod:`selfplay.commands.reports.seeds`'.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from envs.registry import get_env
from selfplay.atomic import write_folder_atomic
from selfplay.commands.reports import figures, seeds
from selfplay.commands.reports.answers import strategy_kind
from selfplay.commands.reports.document import Document, Section, Table
from selfplay.run import RunRecord
from tournaments.competence import YARDSTICK, parity, wilson
from tournaments.ratings import headline_rating

if TYPE_CHECKING:
    from selfplay.commands.experiment import ExperimentConfig, RunSpec
    from tournaments.folder import Tournament

POOLED = " (pooled)"
"""The anchor name of a mixture arm's pooled rows ends so: ``seen (pooled)``, ``held-out (pooled)``."""
METRIC_NAMES = {"bt": "Bradley-Terry rating (Elo scale)", "elo": "Elo rating"}
PAIR_LINES = 6
"""Undetected pairs the summary lists one by one; more are said in one line (every pair is in Head to head)."""


def judged_runs(specs: list[RunSpec]) -> pd.DataFrame:
    """One row per (arm, seed, run, side): every side of every run that learned, with the run's step offset.

    :param specs: the experiment's runs (:meth:`~selfplay.commands.experiment.ExperimentConfig.runs`), each
        trained: its ``run.json`` names the sides that learned
    """
    rows = [
        {"arm": s.arm, "seed": s.seed, "run": str(s.out), "side": side, "offset": s.offset}
        for s in specs
        for side in RunRecord.load(s.out).learning_sides()
    ]
    return pd.DataFrame(rows)


ANCHOR_GAMES = 20
"""Games each final checkpoint must have played against an anchor before the report says whether its arm beats it."""
GOAL_COLUMNS = {"goal": "goal", "anchor_goal": "opponent_goal"}
"""anchor_results' goal columns -> the pair results' columns they average (absent in tables without goals)."""


def anchor_results(
    results: pd.DataFrame, players: pd.DataFrame, anchors: tuple[str, ...], seen: dict | None = None
) -> pd.DataFrame:
    """Per arm and anchor: the final checkpoints' mean score against it, over seeds, with Student's t 95% interval
    over seeds and Wilson's over the games; ``beats_it`` when both lie above one half.

    Rows come arm by arm, in ``anchors`` order.

    :param results: every game from each player's side (:func:`~selfplay.commands.reports.seeds.pair_results`)
    :param players: the learning players (:func:`~selfplay.commands.reports.seeds.learning_players`); only each
        run's last session counts
    :param anchors: the scripted players' names (the tournament's ``anchors``)
    :param seen: arm -> the members of the mixture it trained against; those arms' anchors are marked by
        :func:`~selfplay.commands.reports.answers.strategy_kind`, and each gets two pooled rows, ``seen`` and
        ``held-out``: the mean score over those anchors' games. None or empty: no ``strategies`` column
    """
    last = players["session"] == players.groupby(["arm", "seed"])["session"].transform("max")
    who = players[last].set_index("player")[["arm", "seed"]]
    games = results[results["opponent"].isin(anchors)].join(who, on="player", how="inner")
    seen = seen or {}
    games["strategies"] = [
        strategy_kind(anchor, seen[arm]) if arm in seen else "" for arm, anchor in zip(games["arm"], games["opponent"])
    ]
    pooled = games[games["strategies"].isin(["seen", "held-out"])]
    parts = [
        *(
            ((arm, anchor, kind), part)
            for (arm, anchor, kind), part in games.groupby(["arm", "opponent", "strategies"], sort=False)
        ),
        *(
            ((arm, f"{kind}{POOLED}", kind), part)
            for (arm, kind), part in pooled.groupby(["arm", "strategies"], sort=False)
        ),
    ]
    rows = []
    for (arm, anchor, kind), part in parts:
        per_seed = part.groupby("seed")["score"].mean().to_numpy(float)
        mean, low, high = seeds.t_interval(per_seed)
        low, high = np.clip([low, high], 0.0, 1.0)  # a score lies in [0, 1]: clipping keeps the coverage
        games_low, games_high = wilson(float(part["score"].sum()), len(part))
        each = int(part.groupby(["player", "opponent"]).size().min())
        clear = bool(low > 0.5 and games_low > 0.5 and each >= ANCHOR_GAMES)
        rows.append(
            {"arm": arm, "anchor": anchor, "strategies": kind, "games": len(part), "games_each": each}
            | {"seeds": len(per_seed), "win_rate": mean, "ci_low": low, "ci_high": high, "worst_seed": per_seed.min()}
            | {"games_low": games_low, "games_high": games_high, "beats_it": clear}
            | {name: part[column].mean() if column in part else np.nan for name, column in GOAL_COLUMNS.items()}
        )
    table = _against_difficulty(pd.DataFrame(rows))
    arms = list(dict.fromkeys(players["arm"]))
    order = {name: k for k, name in enumerate([*anchors, f"seen{POOLED}", f"held-out{POOLED}"])}
    table = table.sort_values(
        ["arm", "anchor"], key=lambda c: c.map(arms.index if c.name == "arm" else order.get), ignore_index=True
    )
    return table if seen else table.drop(columns="strategies")


def _against_difficulty(table: pd.DataFrame) -> pd.DataFrame:
    """``above_mean``: each arm's score on an anchor less the mean over every arm's on it (how hard the anchor is
    for this study's agents); a pooled row's is the mean of its anchors'. A seen-vs-held-out gap read on these
    is brittleness, not the strategies' difficulty: the raw gap mixes the two (the rammer is easier than the
    sniper for every arm, trained on it or not)."""
    single = ~table["anchor"].str.endswith(POOLED)
    difficulty = table[single].groupby("anchor")["win_rate"].mean()
    table["above_mean"] = np.where(single, table["win_rate"] - table["anchor"].map(difficulty), np.nan)
    for (arm, kind), part in table[single & table["strategies"].isin(["seen", "held-out"])].groupby(
        ["arm", "strategies"]
    ):
        table.loc[(table["arm"] == arm) & (table["anchor"] == f"{kind}{POOLED}"), "above_mean"] = part[
            "above_mean"
        ].mean()
    return table


def elo_table(final: pd.DataFrame, matches: pd.DataFrame, rounds: int, k: float) -> pd.DataFrame:
    """Seed 002's Table 1 layout: the Elo parameters, then each arm's final Elo (mean over seeds).

    :param final: one row per run at its last session, with an ``elo`` column
        (:func:`~selfplay.commands.reports.seeds.final_scores`)
    :param matches: the tournament's match table; its median ``steps`` is the episode length shown
    :param rounds: the tournament's Elo rounds (sampled rating updates; seed 002: 200), as shown
    :param k: the tournament's Elo update rate, as shown
    :return: two columns, metric and value
    """
    rows = [
        {"metric": "Evaluation rounds", "value": rounds},
        {"metric": "Update rate (k)", "value": k},
        {"metric": "Episode length (steps, median)", "value": float(matches["steps"].median())},
    ]
    for arm, part in final.groupby("arm", sort=False):
        elo = part["elo"].to_numpy(float)
        rows.append({"metric": f"{arm} Elo rating", "value": float(elo.mean())})
        rows.append({"metric": f"{arm} Elo, seeds min..max", "value": f"{elo.min():.0f}..{elo.max():.0f}"})
    return pd.DataFrame(rows)


def _anchors_section(anchors: pd.DataFrame, goal: str) -> Section:
    """The arms' final checkpoints against each scripted anchor (``goal``: what the game's task is)."""
    return Section(
        "Against the anchors",
        [
            "Each arm's final checkpoints against the scripted players: the mean score over seeds "
            "(draws count half) with Student's t 95% interval over seeds (none with one seed), and Wilson's "
            "95% interval over the games themselves (games_low, games_high); beats_it: both intervals above "
            "0.5; goal and anchor_goal: the share of those games in which the arm and the anchor did the game's "
            f"task by the end ({goal}). above_mean: the arm's score less the mean over every arm on that anchor "
            "(how hard the anchor is for this study's agents); a brittleness claim reads seen against held-out on "
            "it."
        ],
        [Table("anchors", anchors, "final checkpoints against the anchors")],
    )


def build_experiment_report(cfg: ExperimentConfig, specs: list[RunSpec], result: Tournament) -> Path:
    """Write the experiment's report folder (ratings over seeds, head-to-head, anchors, curves) from its tournament;
    returns the folder.

    :param cfg: the experiment; the folder is ``cfg.out / "report"``, replaced as a whole
    :param specs: its runs, all trained
    :param result: the tournament that rated every checkpoint of those runs
    """
    runs, sides = seeds.common_sides(judged_runs(specs))
    players = seeds.learning_players(result.ratings, runs)
    scores = seeds.run_scores(players)
    final = seeds.final_scores(scores)
    metric = headline_rating(final)
    summary = seeds.arm_summary(final, metric).merge(seeds.arm_changes(scores, metric), on="arm", how="left")
    starts_apart = seeds.unequal_starts(scores, metric)
    results = seeds.pair_results(result.matches)
    h2h = seeds.head_to_head(results, players)
    seen = {a.name: a.train.pool_mixture for a in cfg.arms if a.train.pool == "mixture"}
    anchors = anchor_results(results, players, cfg.tournament["anchors"], seen)
    curves = seeds.curves(scores, metric)
    starts = {a.name: a.init.partition("@")[0] for a in cfg.arms}
    sessions = {  # seed 004's Table 2 compares arms that start from the same runs (sct and fot from a foundation)
        (row.arm_a, row.arm_b): seeds.sessions_table(results, players, row.arm_a, row.arm_b)
        for row in h2h.itertuples(index=False)
        if starts[row.arm_a] == starts[row.arm_b]
    }
    elo = elo_table(final, result.matches, cfg.tournament.get("rounds", 200), cfg.tournament.get("k", 32.0))

    def fill(folder: Path) -> None:
        fig = folder / "figures"
        fig.mkdir()
        arms = ", ".join(a.name for a in cfg.arms)
        doc = Document(f"Experiment {cfg.file.stem}: {arms} over seeds {list(cfg.seeds)}")
        goals = get_env(cfg.env).goals
        doc.summary = [
            _preregistration(cfg),
            *_starting_point(summary, sides, starts_apart),
            *_summary(summary, h2h, anchors, metric, next(iter(goals.values()), "did the game's task")),
        ]
        doc.warnings = list(result.warnings)
        doc.sections = [
            _setup_section(cfg, specs),
            _ratings_section(summary, final, curves, metric, fig),
            _head_to_head_section(h2h, sessions, fig),
            _anchors_section(anchors, next(iter(goals.values()), "none for this game")),
            Section(
                "Seed 002's Table 1 layout",
                ["Elo after the tournament's rounds over every game (seed 002: 200 rounds, k = 32)."],
                [Table("elo_table1", elo, "Elo ratings, mean over seeds")],
            ),
        ]
        doc.write(folder)

    return write_folder_atomic(cfg.out / "report", fill, replace=True)


def _summary(summary: pd.DataFrame, h2h: pd.DataFrame, anchors: pd.DataFrame, metric: str, task: str) -> list[str]:
    ranked = [
        f"{r.arm} {r.mean:.0f}" + (f" [{r.ci_low:.0f}, {r.ci_high:.0f}]" if np.isfinite(r.ci_low) else "")
        for r in summary.itertuples(index=False)
    ]
    lines = [
        f"Ranked by the mean over seeds of the final {METRIC_NAMES[metric]}: {', '.join(ranked)} "
        "(Student's t 95% interval over seeds)."
    ]
    undetected = h2h[h2h["verdict"] == seeds.NO_DIFFERENCE]
    for r in h2h.itertuples(index=False):
        if r.verdict != seeds.NO_DIFFERENCE or len(undetected) <= PAIR_LINES:
            lines.append(f"{r.arm_a} vs {r.arm_b}: {r.verdict} ({_pair_evidence(r, len(h2h))}).")
    if len(undetected) > PAIR_LINES:
        closest = undetected.sort_values(["p_holm", "p_value"]).iloc[0]
        share = "All" if len(undetected) == len(h2h) else f"{len(undetected)} of the"
        lines.append(
            f"{share} {len(h2h)} pairs of arms: {seeds.NO_DIFFERENCE}, each listed in Head to head; "
            f"the closest, {closest.arm_a} vs {closest.arm_b} ({_pair_evidence(closest, len(h2h))})."
        )
    pooled = anchors["anchor"].str.endswith(POOLED)
    for arm, part in anchors[pooled].groupby("arm", sort=False):
        by_kind = {r.strategies: r for r in part.itertuples(index=False)}
        text = ", ".join(
            f"{r.strategies} strategies {r.win_rate:.2f} [{r.ci_low:.2f}, {r.ci_high:.2f}] ({r.above_mean:+.2f} "
            "against every arm's mean on them)"
            for r in by_kind.values()
        )
        gap = ""
        if {"seen", "held-out"} <= set(by_kind):
            drop = by_kind["held-out"].above_mean - by_kind["seen"].above_mean
            gap = (
                f" Against difficulty, held-out less seen is {drop:+.2f}: brittleness shows as a negative gap on "
                "this scale, not as a low raw held-out score."
            )
        lines.append(f"{arm}, trained against a mixture: {text} (mean score over seeds, t 95% interval).{gap}")
    for arm, part in anchors[~pooled].groupby("arm", sort=False):
        lines.append(_anchor_line(arm, part))
    for r in anchors[anchors["anchor"] == YARDSTICK].itertuples(index=False):
        stand = parity(min(r.ci_low, r.games_low), max(r.ci_high, r.games_high))  # both intervals must clear 0.5
        goal = (
            f"; it {task} in {r.goal:.0%} of those games, the {YARDSTICK} in {r.anchor_goal:.0%}"
            if np.isfinite(r.goal)
            else ""
        )
        lines.append(
            f"Against the {YARDSTICK} (the competence yardstick): {r.arm} scores {r.win_rate:.2f} "
            f"(95% CI over seeds [{r.ci_low:.2f}, {r.ci_high:.2f}], Wilson over its {r.games} games "
            f"[{r.games_low:.2f}, {r.games_high:.2f}]): {stand} parity{goal}."
        )
    return lines


def _starting_point(summary: pd.DataFrame, sides: list[str], apart: list[tuple[str, str, float]]) -> list[str]:
    """Which sides the arms are scored on, where each started, how far each moved, and whether they started level."""
    lines = []
    if sides:
        lines.append(
            f"Like for like: every arm is scored on its {' and '.join(sides)} side{'s' if len(sides) > 1 else ''} "
            "only, the side every arm trains (sct's other team is left out of every comparison below)."
        )
    moved = [
        f"{r.arm} {r.start:.0f} -> {r.start + r.change:.0f} (change {r.change:+.0f}"
        + (f" [{r.change_low:+.0f}, {r.change_high:+.0f}])" if np.isfinite(r.change_low) else ", one seed)")
        for r in summary.itertuples(index=False)
        if np.isfinite(r.start)
    ]
    if not moved:
        lines.append(
            "Only each run's last checkpoint was rated (tournament.checkpoints): the report cannot say where the "
            "arms started or how far each moved; rate every checkpoint for that."
        )
        return lines
    lines.append(f"From the first checkpoint (session 1) to the last: {', '.join(moved)} (t 95% intervals over seeds).")
    if apart:
        pairs = ", ".join(f"{a} and {b} (Welch p = {p:.3f})" for a, b, p in apart)
        lines.append(
            f"The arms start unequal: {pairs} differ at session 1, before training; compare their changes, "
            "not their final levels."
        )
    else:
        lines.append("The arms start level: no two differ at session 1 (Welch's t test over seeds, p >= 0.05).")
    return lines


def _anchor_line(arm: str, part: pd.DataFrame) -> str:
    """Which anchors ``arm`` beats, each with its interval over seeds and its games, or why it cannot tell."""

    def evidence(r) -> str:
        if not np.isfinite(r.ci_low):
            wilson_only = f"Wilson [{r.games_low:.2f}, {r.games_high:.2f}]"
            return f"{r.anchor} ({r.win_rate:.2f}, one seed, {wilson_only} over {r.games} games)"
        low, high = min(r.ci_low, r.games_low), max(r.ci_high, r.games_high)
        return f"{r.anchor} ({r.win_rate:.2f} [{low:.2f}, {high:.2f}], {r.seeds} seeds, {r.games} games)"

    rows = list(part.itertuples(index=False))
    few = [r for r in rows if r.games_each < ANCHOR_GAMES]
    beaten = [evidence(r) for r in rows if r.beats_it]
    missed = [evidence(r) for r in rows if not r.beats_it and r not in few]
    text = f"{arm} beats {', '.join(beaten) or 'no anchor'}" + (f"; not {', '.join(missed)}" if missed else "")
    if few:
        text += (
            f"; too few games to tell for {', '.join(evidence(r) for r in few)}: {min(r.games_each for r in few)} "
            f"a checkpoint, under the {ANCHOR_GAMES} a verdict needs (tournament.anchor_seeds)"
        )
    return text + (
        " (mean score over seeds; the interval spans Student's t over seeds and Wilson's over the games, and "
        "beating an anchor needs both above 0.5)."
    )


def _preregistration(cfg: ExperimentConfig) -> str:
    """The file's ``[study]`` table in a sentence, or that it has none."""
    study = cfg.study
    if not (study.hypothesis or study.primary_metric or study.tuning_seeds):
        return (
            f"Not pre-registered: {cfg.file.name} states no [study] (hypothesis, primary metric, tuning seeds), "
            "so every comparison below is exploratory."
        )
    parts = [f"Pre-registered in {cfg.file.name}:"]
    if study.hypothesis:
        parts.append(f"hypothesis: {study.hypothesis.rstrip('.')};")
    parts.append(f"primary metric: {study.primary_metric or 'not stated'};")
    shared = study.overlap(cfg.seeds)
    if not study.tuning_seeds:
        parts.append("no tuning seeds stated.")
    elif shared:
        parts.append(
            f"tuning seeds {list(study.tuning_seeds)}, of which {shared} are reported too "
            "(tuning_seeds_overlap = true): these verdicts rest partly on seeds the settings were tuned on."
        )
    else:
        parts.append(f"tuning seeds {list(study.tuning_seeds)}, none of them reported.")
    return " ".join(parts)


def _pair_evidence(r, pairs: int) -> str:
    """The numbers behind one head-to-head verdict: the win rate, its interval and test, or why there is none."""
    if not np.isfinite(r.ci_low):
        return f"win rate of {r.arm_a} {r.win_rate_a:.2f} over {r.seed_pairs} seed pairs: too few seeds to tell"
    text = (
        f"win rate of {r.arm_a} {r.win_rate_a:.2f}, 95% CI [{r.ci_low:.2f}, {r.ci_high:.2f}] over {r.seed_pairs} "
        f"seed pairs, p = {r.p_value:.3f}, Holm-corrected over {pairs} pair{'s' if pairs > 1 else ''} "
        f"p = {r.p_holm:.3f}"
    )
    if r.verdict == seeds.NO_DIFFERENCE and r.detectable < 0.5:
        text += f"; the smallest difference this study could detect: {r.detectable:.2f} from 0.5"
    elif r.verdict == seeds.NO_DIFFERENCE:
        text += f"; with {r.df + 1} seeds in the smaller arm not even a win rate of 0 or 1 could be detected"
    return text + f"; P({r.arm_a} rates above {r.arm_b}) = {r.p_improvement:.2f}"


def _setup_section(cfg: ExperimentConfig, specs: list[RunSpec]) -> Section:
    rows = [
        {
            "arm": s.arm,
            "seed": s.seed,
            "run": str(s.out),
            "paradigm": s.cfg.paradigm,
            "timesteps": s.cfg.timesteps,
            "init": s.cfg.init or "-",
            "checkpoints": ", ".join(map(str, s.cfg.checkpoint_steps())),
        }
        for s in specs
    ]
    t = cfg.tournament
    which = {"all": "Every checkpoint", "last": "The last checkpoint"}.get(str(t.get("checkpoints")), "Checkpoints")
    anchor_games = max(t.get("seeds", 1), t.get("anchor_seeds", 0)) * 2
    text = [
        f"From {cfg.file}: env {cfg.env}, seeds {list(cfg.seeds)}. {which} of every run played one tournament "
        f"with the anchors {', '.join(t['anchors'])} ({t.get('seeds')} seeds per pairing, each with sides swapped, "
        f"greedy actions; {anchor_games} games between each run's last checkpoint and each anchor). The seed is "
        "the unit: every interval is "
        "Student's t over seeds (selfplay/commands/reports/seeds.py says why, and the tests check its coverage at 3, 5 "
        "and 10 seeds), and the verdicts of all pairs are Holm-corrected together."
    ]
    return Section("Setup", text, [Table("runs", pd.DataFrame(rows), "the runs")])


def _ratings_section(summary, final, curves, metric: str, fig: Path) -> Section:
    name = METRIC_NAMES[metric]
    text = [
        f"A run's score is the mean {name} of its learning sides (sct: red and blue) in the tournament. "
        "Per arm: the mean over seeds with Student's t 95% interval, the median and the range."
    ]
    section = Section("Ratings over seeds", text, [Table("arm_ratings", summary, f"final {name} per arm")])
    caption = "each run's final score (step: env steps trained to that checkpoint, its init run's included)"
    section.tables.append(Table("run_scores", final, caption, show=len(final) <= 24))
    section.tables.append(Table("curves", curves, "median and IQR over seeds at each checkpoint", show=False))
    section.figures.append(
        ("final score per arm", figures.arm_intervals(summary, final, metric, fig / "arm_ratings.png", name))
    )
    section.figures.append(("score over training", figures.seed_curves(curves, fig / "curves.png", name)))
    return section


def _head_to_head_section(h2h: pd.DataFrame, sessions: dict, fig: Path) -> Section:
    text = [
        "Final checkpoints against each other. win_rate_a: the mean over every pair of seeds (one of A, one of B) "
        "of A's mean score in their games; its 95% interval is Student's t with a standard error over both "
        "arms' seeds. p_value: its t test against 0.5; p_holm: corrected with Holm's method over every pair of "
        "this report. detectable: the smallest distance from 0.5 the test finds with 80% power at Holm's "
        "strictest level. return_a: A's mean return in those games. p_improvement: the probability that a seed "
        f"of A ends with a higher rating than a seed of B. The verdict says A beats B only when p_holm < "
        f"{seeds.ALPHA}, else '{seeds.NO_DIFFERENCE}'."
    ]
    section = Section("Head to head", text, [Table("head_to_head", h2h, "every pair of arms", empty="one arm only")])
    if not h2h.empty:
        section.figures.append(("head-to-head win rates", figures.win_matrix(h2h, fig / "head_to_head.png")))
    for (a, b), table in sessions.items():
        section.tables.append(
            Table(
                f"sessions_{a}_vs_{b}",
                table,
                f"seed 004's Table 2 layout: {a}'s return against {b} at each checkpoint (session), both at the "
                "same checkpoint, outliers clipped to the 5th-95th percentile; the interval is over seed pairs",
                empty="the arms have no checkpoints in common",
            )
        )
    return section
