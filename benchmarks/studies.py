"""What the pre-registered study benchmarks share (``exploration.py``, ``league.py``, ``skills.py``): an experiment
file's runs trained seed by seed over several sessions, every arm checkpoint judged against the heuristic team,
the curves and their areas, carried between machines (:mod:`carry`), its report, and the command line every one
of them takes (``CASE --study FILE --until STEP --jobs N --carried DIR``)."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping
from pathlib import Path

import carry
import numpy as np
import pandas as pd
from competence import judged, judged_steps, trained

from selfplay.commands.experiment import ExperimentConfig, RunSpec, default_jobs, job_pool, load_experiment
from selfplay.commands.reports.seeds import t_interval
from selfplay.errors import UsageError
from selfplay.run import RunRecord
from tournaments.competence import YARDSTICK

Case = Callable[[argparse.Namespace], object]
GAMES = 20  # held-out game seeds per judgement, each played with the colours swapped
SIDES = ("red", "blue")
BASE_ARMS = ("clone",)  # trained whole, never judged: the start of every arm


def seed_runs(study: ExperimentConfig, seed: int) -> list[RunSpec]:
    """The seed's runs in training order (its clone first).

    :param study: the experiment
    :param seed: one of its seeds
    """
    return [spec for spec in study.runs() if spec.seed == seed]


def train_and_judge(study_file: Path, seed: int, until: int | None, judge: bool = True) -> int:
    """Train the seed's runs (its clone whole, each arm up to ``until`` env steps this time) and, with ``judge``,
    every arm checkpoint of each colour against the heuristic team (:data:`GAMES` seeds x 2 colours, cached).

    :param study_file: the experiment file
    :param seed: the seed whose runs train
    :param until: env steps each arm run stops at this time (a checkpoint step); None: its budget
    :param judge: judge the checkpoints too
    :return: ``seed``
    """
    study = load_experiment(study_file)
    for spec in seed_runs(study, seed):
        base = spec.arm in BASE_ARMS
        trained(spec.out, spec.cfg, None if base else until, progress=False)
        if judge and not base:
            for step in judged_steps(spec.out, SIDES[0], GAMES):
                for side in SIDES:
                    judged(spec.out, step, side, YARDSTICK, GAMES)
    return seed


def curves(study: ExperimentConfig, base_arms: tuple[str, ...] = BASE_ARMS) -> pd.DataFrame:
    """One row per arm run, side and judged checkpoint: ``arm``, ``seed``, ``side``, ``step``, ``fraction`` (of
    the arm's budget), ``score`` against the heuristic team.

    :param study: the experiment (its runs' folders and cached judgements are read)
    :param base_arms: arms never judged
    """
    rows = []
    for spec in study.runs():
        if spec.arm in base_arms or not spec.out.exists():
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


def draw_curves(scores: pd.DataFrame, arms: list[str], budget: int, path: Path, title: str) -> Path:
    """Each arm's score against the heuristic team over its budget: every seed's team-mean curve thin, their
    mean over seeds thick; the PNG ``path``.

    :param scores: as :func:`curves` gives them
    :param arms: the arms to draw, in legend order
    :param budget: each arm's env steps (the x axis is its fraction)
    :param path: the PNG to write
    :param title: the figure's title
    """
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
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def restored(args: argparse.Namespace) -> ExperimentConfig:
    """The study ``args.study``, with what ``carry`` saved (``args.carried``) put back into its folder."""
    study = load_experiment(args.study)
    for line in carry.restore(args.carried, study.out):
        print(line, flush=True)
    return study


def train_seeds(args: argparse.Namespace, train_seed: Callable[[Path, int, int | None], int]) -> None:
    """``train_seed(study file, seed, until)`` for every seed of the study, ``--jobs`` seeds at a time in worker
    processes (:func:`selfplay.commands.experiment.job_pool`), after the carried runs are put back."""
    study = restored(args)
    if args.jobs == 1:
        for seed in study.seeds:
            train_seed(args.study, seed, args.until)
        return
    n = len(study.seeds)
    with job_pool(min(args.jobs, n)) as pool:  # its workers end with this process, never train on as orphans
        for seed in pool.map(train_seed, [args.study] * n, study.seeds, [args.until] * n):
            print(f"seed {seed}: trained", flush=True)


def report(args: argparse.Namespace) -> Path:
    """The experiment's tournament and report once every run is finished (runs reused); its folder."""
    from selfplay.commands.experiment import run_experiment  # deferred: the tournament's imports, this case only

    study = load_experiment(args.study)
    unfinished = [s.name for s in study.runs() if RunRecord.load(s.out).status != "finished"]
    if unfinished:
        raise SystemExit(f"unfinished runs: {', '.join(unfinished)}; run `train` to the budget first")
    folder = run_experiment(study, jobs=args.jobs, progress=False)
    print(f"report: {folder / 'report.html'}")
    return folder


def ratio_line(name: str, ratios, note: str = "") -> str:
    """A benchmark's ``RATIO`` line: the mean of the per-seed ratios with its Student's t 95% interval over the
    seeds (:func:`~selfplay.commands.reports.seeds.t_interval`), its lower bound clipped at 0 (a ratio of scores is
    never negative), then each seed's ratio and ``note``.

    :param name: the line's name
    :param ratios: one ratio per seed, in the seeds' order
    :param note: appended after the per-seed ratios (``"; 3 seeds"``)
    """
    mean, low, high = t_interval(ratios)
    per_seed = ", ".join(f"{r:.2f}" for r in ratios)
    return f"RATIO {name}={mean:.2f} [{max(low, 0.0):.2f}, {high:.2f}] ({per_seed}{note})"


def judged_curves(args: argparse.Namespace) -> tuple[ExperimentConfig, pd.DataFrame]:
    """The study (its carried runs restored) and its :func:`curves`; says so when nothing is judged yet.

    :param args: the parsed command line (``--study``, ``--carried``)
    """
    experiment = restored(args)
    scores = curves(experiment)
    if scores.empty:
        print("nothing judged yet: run `train` first")
    return experiment, scores


def case_figure(args: argparse.Namespace, title: str) -> None:
    """Every arm's curve against the heuristic team into ``args.figure`` (a benchmark's ``figure`` case).

    :param args: the parsed command line (``--study``, ``--carried``, ``--figure``)
    :param title: the figure's title
    """
    experiment, scores = judged_curves(args)
    if scores.empty:
        return
    arms = [a.name for a in experiment.arms if a.name not in BASE_ARMS]
    budget = max(s.cfg.timesteps for s in experiment.runs() if s.arm not in BASE_ARMS)
    print(f"wrote {draw_curves(scores, arms, budget, args.figure, title)}")


def case_report(args: argparse.Namespace) -> None:
    """The experiment's tournament and report (:func:`report`), then its head-to-head table (with the verdicts).

    :param args: the parsed command line
    """
    table = report(args) / "tables" / "head_to_head.csv"
    if table.exists():  # a study of one arm has no pairs
        print(f"\nhead_to_head:\n{pd.read_csv(table).to_string(index=False)}")


def case_carry(args: argparse.Namespace) -> None:
    """Save what the next session needs into ``args.carried`` (commit it)."""
    study = load_experiment(args.study)
    for line in carry.save(study.out, args.carried):
        print(f"carried {line}")
    print(f"wrote {args.carried}: commit it to go on from here on a fresh clone")


def main(
    doc: str,
    cases: Mapping[str, Case],
    study: Path,
    carried: str,
    base_arms: tuple[str, ...],
    figure: Path | None = None,
) -> None:
    """Parse the command line and run the case it names.

    :param doc: the benchmark's module docstring; its first paragraph is the description
    :param cases: case name -> what it runs with the parsed arguments
    :param study: the default experiment file
    :param carried: the benchmark's folder under ``benchmarks/carried/``
    :param base_arms: arms trained whole (the clone), whose checkpoints ``--until`` does not name
    :param figure: the default of ``--figure``, the curves' PNG (benchmarks with a ``figure`` case); None: no option
    """
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("case", choices=sorted(cases))
    parser.add_argument("--study", type=Path, default=study, help="the experiment file (default: the study's)")
    parser.add_argument("--until", type=int, default=None, help="stop each arm run at this many env steps, this time")
    parser.add_argument("--jobs", type=int, default=default_jobs(), help="runs at once (default: one a core)")
    parser.add_argument("--carried", type=Path, default=carry.CARRIED / carried, help="what `carry` saved")
    if figure is not None:
        parser.add_argument("--figure", type=Path, default=figure, help="the curves' PNG (default: docs/figures/)")
    args = parser.parse_args()
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    try:
        loaded = load_experiment(args.study)
    except UsageError as e:
        parser.error(str(e))
    steps = {step for s in loaded.runs() if s.arm not in base_arms for step in s.cfg.checkpoint_steps()}
    if args.until is not None and args.until not in steps:
        parser.error(f"--until must be a checkpoint step of the arms: one of {', '.join(map(str, sorted(steps)))}")
    cases[args.case](args)
