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

from pathlib import Path

import numpy as np
import pandas as pd
import studies
from competence import interval, judged, judged_steps, trained

from selfplay.commands.experiment import ExperimentConfig, RunSpec, load_experiment
from selfplay.commands.reports.seeds import t_interval
from tournaments.competence import YARDSTICK

STUDY = Path(__file__).parent.parent / "experiments" / "lander_exploration.toml"
FIGURE = Path(__file__).parent.parent / "docs" / "figures" / "exploration_curves.png"
GAMES = 20  # held-out game seeds per judgement, each played with the colours swapped
SIDES = ("red", "blue")
BASE_ARMS = ("clone",)  # trained whole, never judged: the start of every arm
RATIOS = {"entropy_vs_eps_auc": ("entropy", "epsilon"), "entropy_vs_baseline_auc": ("entropy", "baseline")}


def seed_runs(study: ExperimentConfig, seed: int) -> list[RunSpec]:
    """The seed's runs in training order (its clone first)."""
    return [spec for spec in study.runs() if spec.seed == seed]


def train_seed(study_file: Path, seed: int, until: int | None) -> int:
    """Train the seed's runs (each arm up to ``until`` env steps this time) and judge every arm checkpoint."""
    study = load_experiment(study_file)
    for spec in seed_runs(study, seed):
        base = spec.arm in BASE_ARMS
        trained(spec.out, spec.cfg, None if base else until, progress=False)
        if not base:
            for step in judged_steps(spec.out, SIDES[0], GAMES):
                for side in SIDES:
                    judged(spec.out, step, side, YARDSTICK, GAMES)
    return seed


def curves(study: ExperimentConfig) -> pd.DataFrame:
    """One row per arm run, side and judged checkpoint: ``arm``, ``seed``, ``side``, ``step``, ``fraction`` (of
    the arm's budget), ``score`` against the heuristic team."""
    rows = []
    for spec in study.runs():
        if spec.arm in BASE_ARMS or not spec.out.exists():
            continue
        for step in judged_steps(spec.out, SIDES[0], GAMES):
            for side in SIDES:
                score = judged(spec.out, step, side, YARDSTICK, GAMES)["score"]
                rows.append(
                    {"arm": spec.arm, "seed": spec.seed, "side": side, "step": step}
                    | {"fraction": step / spec.cfg.timesteps, "score": score}
                )
    return pd.DataFrame(rows)


def areas(scores: pd.DataFrame, upto: float) -> pd.DataFrame:
    """Per arm and seed: the area under the team-mean score curve from 0 to ``upto`` of the budget, over
    ``upto`` (so a constant score s has area s). Runs that have not reached ``upto`` are left out.

    :param scores: as :func:`curves` gives them
    :param upto: the fraction of the budget every compared run reached
    """
    team = scores[scores["fraction"] <= upto + 1e-9].groupby(["arm", "seed", "fraction"])["score"].mean()
    rows = []
    for (arm, seed), curve in team.groupby(level=["arm", "seed"]):
        x = curve.index.get_level_values("fraction").to_numpy()
        if x.max() < upto - 1e-9:
            continue
        rows.append({"arm": arm, "seed": seed, "auc": float(np.trapezoid(curve.to_numpy(), x) / upto)})
    return pd.DataFrame(rows)


def case_train(args) -> None:
    studies.train_seeds(args, train_seed)
    case_table(args)


def judged_curves(args) -> tuple[ExperimentConfig, pd.DataFrame]:
    """The study (its carried runs restored) and its :func:`curves`; says so when nothing is judged yet."""
    experiment = studies.restored(args)
    scores = curves(experiment)
    if scores.empty:
        print("nothing judged yet: run `train` first")
    return experiment, scores


def case_table(args) -> None:
    experiment, scores = judged_curves(args)
    if scores.empty:
        return
    upto = float(scores.groupby(["arm", "seed"])["fraction"].max().min())  # the fraction every run reached
    team = scores.groupby(["arm", "seed", "step"])["score"].mean().unstack("step")
    print(f"score against the heuristic team (mean of red and blue, {GAMES} seeds x 2 colours each), by checkpoint:")
    print(team.round(2).to_string())
    if upto <= 0:
        print("\nno area yet: some arm has no checkpoint judged past its start")
        return
    auc = areas(scores, upto).pivot(index="arm", columns="seed", values="auc")
    auc["mean [95% t interval]"] = [interval(list(row.dropna())) for _, row in auc.iterrows()]
    print(f"\narea under the curve, 0 to {upto:.0%} of the budget:")
    print(auc.round(3).to_string())
    for name, (a, b) in RATIOS.items():
        if a in auc.index and b in auc.index:
            seeds = list(experiment.seeds)
            ratios = (auc.loc[a, seeds] / auc.loc[b, seeds]).to_numpy(dtype=float)
            mean, low, high = t_interval(ratios)
            per_seed = ", ".join(f"{r:.2f}" for r in ratios)
            print(f"RATIO {name}={mean:.2f} [{low:.2f}, {high:.2f}] ({per_seed}; to {upto:.0%} of the budget)")


def case_report(args) -> None:
    folder = studies.report(args)
    for table in ("head_to_head", "verdicts"):
        path = folder / "tables" / f"{table}.csv"
        if path.exists():
            print(f"\n{table}:\n{pd.read_csv(path).to_string(index=False)}")


def draw_curves(scores: pd.DataFrame, arms: list[str], budget: int, path: Path) -> Path:
    """Each arm's score against the heuristic team over its budget: every seed's team-mean curve thin, their
    mean over seeds thick (:func:`curves`' rows); the PNG ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    team = scores.groupby(["arm", "seed", "fraction"], as_index=False)["score"].mean()
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, arm in enumerate(a for a in arms if a in set(team["arm"])):
        mine, colour = team[team["arm"] == arm], colours[k % len(colours)]
        for _, seed_curve in mine.groupby("seed"):
            ax.plot(seed_curve["fraction"], seed_curve["score"], color=colour, lw=0.7, alpha=0.35)
        mean = mine.groupby("fraction")["score"].mean()
        label = f"{arm} (mean of {mine['seed'].nunique()} seeds)"
        ax.plot(mean.index, mean.to_numpy(), "o-", color=colour, lw=2, label=label)
    ax.axhline(0.5, color="black", lw=0.8, ls="--")
    ax.set_xlabel(f"fraction of each arm's budget ({budget:,} env steps of SCT from the clone)")
    ax.set_ylabel("score against the heuristic team")
    ax.set_ylim(0, 1)
    ax.set_title(f"Exploration strategies (seed 003), lander SCT: {GAMES} seeds x 2 colours x 2 teams a point")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def case_figure(args) -> None:
    experiment, scores = judged_curves(args)
    if scores.empty:
        return
    arms = [a.name for a in experiment.arms if a.name not in BASE_ARMS]
    budget = max(s.cfg.timesteps for s in experiment.runs() if s.arm not in BASE_ARMS)
    print(f"wrote {draw_curves(scores, arms, budget, args.figure)}")


CASES = {
    "train": case_train,
    "table": case_table,
    "figure": case_figure,
    "report": case_report,
    "carry": studies.case_carry,
}


def main() -> None:
    def figure_option(parser) -> None:
        parser.add_argument("--figure", type=Path, default=FIGURE, help="the curves' PNG (default: docs/figures/)")

    studies.main(__doc__, CASES, STUDY, "exploration", BASE_ARMS, figure_option)


if __name__ == "__main__":
    main()
