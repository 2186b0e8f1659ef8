"""What the pre-registered study benchmarks share (``exploration.py``, ``league.py``): an experiment file's runs
trained seed by seed over several sessions, carried between machines (:mod:`carry`), its report, and the command
line every one of them takes (``CASE --study FILE --until STEP --jobs N --carried DIR``)."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping
from pathlib import Path

import carry

from selfplay.commands.experiment import ExperimentConfig, default_jobs, job_pool, load_experiment
from selfplay.errors import UsageError
from selfplay.run import RunRecord

Case = Callable[[argparse.Namespace], object]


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
    more: Callable[[argparse.ArgumentParser], None] | None = None,
) -> None:
    """Parse the command line (``more`` adds a benchmark's own options) and run the case it names.

    :param doc: the benchmark's module docstring; its first paragraph is the description
    :param cases: case name -> what it runs with the parsed arguments
    :param study: the default experiment file
    :param carried: the benchmark's folder under ``benchmarks/carried/``
    :param base_arms: arms trained whole (the clone), whose checkpoints ``--until`` does not name
    """
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("case", choices=sorted(cases))
    parser.add_argument("--study", type=Path, default=study, help="the experiment file (default: the study's)")
    parser.add_argument("--until", type=int, default=None, help="stop each arm run at this many env steps, this time")
    parser.add_argument("--jobs", type=int, default=default_jobs(), help="runs at once (default: one a core)")
    parser.add_argument("--carried", type=Path, default=carry.CARRIED / carried, help="what `carry` saved")
    if more is not None:
        more(parser)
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
