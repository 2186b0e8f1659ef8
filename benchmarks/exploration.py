"""Seed 003's exploration strategies on PPO seats, compared over seeds: ``experiments/lander_exploration.toml``.

    python benchmarks/exploration.py train --until 150000  # the clones, then every arm to 150k (resumable)
    python benchmarks/exploration.py table                 # per-seed AUC table and the RATIO lines
    python benchmarks/exploration.py figure                # every arm's curve: docs/figures/exploration_curves.png
    python benchmarks/exploration.py report                # once every run is finished: the experiment's
                                                           # tournament and report, and its head-to-head table
    python benchmarks/exploration.py carry                 # keep the judgements and restart points in the repository

The runs are the experiment file's own (``OUT/ARM_sSEED``, its config exactly), so ``selfplay experiment
experiments/lander_exploration.toml`` finds them finished and goes on to its tournament and report. This
benchmark trains them ``--jobs`` seeds at a time (each seed's clone, then its arms one by one), each arm up to
``--until`` env steps per call (the budget spread over sessions; ``carry`` commits what the next session needs,
:mod:`carry`), and judges every checkpoint of every arm, each colour, against the heuristic team on 20 held-out
seeds x 2 colours (the competence benchmark's judgement, cached as JSON).

Metrics (fixed in the experiment file before it ran): per run, the area under its score-against-the-heuristic
curve over the checkpoints (trapezoid over the fraction of the budget, so 0 to 1; the mean of the red and the
blue team's), and per seed the ratio of two arms' areas. ``RATIO entropy_vs_eps_auc`` is AUC(entropy) /
AUC(epsilon), ``RATIO entropy_vs_baseline_auc`` AUC(entropy) / AUC(baseline): the mean of the per-seed ratios
with its t 95% interval over the seeds (3 seeds: 4.3 standard errors each side).
"""

from __future__ import annotations

import functools
from pathlib import Path

import studies
from competence import interval

STUDY = Path(__file__).parent.parent / "experiments" / "lander_exploration.toml"
FIGURE = Path(__file__).parent.parent / "docs" / "figures" / "exploration_curves.png"
GAMES, BASE_ARMS = studies.GAMES, studies.BASE_ARMS
TITLE = f"Exploration strategies (seed 003), lander SCT: {GAMES} seeds x 2 colours x 2 teams a point"
RATIOS = {"entropy_vs_eps_auc": ("entropy", "epsilon"), "entropy_vs_baseline_auc": ("entropy", "baseline")}


def case_train(args) -> None:
    studies.train_seeds(args, studies.train_and_judge)
    case_table(args)


def case_table(args) -> None:
    experiment, scores = studies.judged_curves(args)
    if scores.empty:
        return
    upto = float(scores.groupby(["arm", "seed"])["fraction"].max().min())  # the fraction every run reached
    team = scores.groupby(["arm", "seed", "step"])["score"].mean().unstack("step")
    print(f"score against the heuristic team (mean of red and blue, {GAMES} seeds x 2 colours each), by checkpoint:")
    print(team.round(2).to_string())
    if upto <= 0:
        print("\nno area yet: some arm has no checkpoint judged past its start")
        return
    auc = studies.areas(scores, upto).pivot(index="arm", columns="seed", values="auc")
    auc["mean [95% t interval]"] = [interval(list(row.dropna())) for _, row in auc.iterrows()]
    print(f"\narea under the curve, 0 to {upto:.0%} of the budget:")
    print(auc.round(3).to_string())
    for name, (a, b) in RATIOS.items():
        if a in auc.index and b in auc.index:
            seeds = list(experiment.seeds)
            ratios = (auc.loc[a, seeds] / auc.loc[b, seeds]).to_numpy(dtype=float)
            print(studies.ratio_line(name, ratios, f"; to {upto:.0%} of the budget"))


CASES: dict[str, studies.Case] = {
    "train": case_train,
    "table": case_table,
    "figure": functools.partial(studies.case_figure, title=TITLE),
    "report": studies.case_report,
    "carry": studies.case_carry,
}


def main() -> None:
    studies.main(__doc__, CASES, STUDY, "exploration", BASE_ARMS, FIGURE)


if __name__ == "__main__":
    main()
