"""Carry a long benchmark over machines that keep nothing but the repository between sessions.

A benchmark whose budget outlasts one sitting (the competence benchmark's 5M env steps from scratch) resumes
its runs from their restart points, but only where ``runs/`` survives. On a fresh clone it does not. So
:func:`save` copies what the benchmark needs to go on into a folder that is committed
(``benchmarks/carried/NAME/``, a few MB): every judgement and wall-time JSON, and per run its ``run.json`` and
its newest checkpoint (an unfinished run's rollouts in progress included; a finished run's without its
``.npz`` files, which only a resume reads). Runs may sit in subfolders (``selfplay exploit``'s learners, in
``exploit/ARM_sSEED/``): every folder that holds runs is carried the same way, its JSON files and ``judged/``
with it. :func:`restore` puts back what ``--out`` lacks, never over a run already there. A restored run has its
newest checkpoint only: its earlier ones live on as the cached judgements, which is all the benchmark's tables
and figures read.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from selfplay.run import RUN_FILE, RunRecord, checkpoint_dir, checkpoint_steps

CARRIED = Path(__file__).parent / "carried"  # committed: one folder per benchmark


def _runs(out: Path) -> list[Path]:
    """Every run folder under ``out``, at any depth (none inside another run)."""
    found: list[Path] = []
    for path in sorted(out.rglob(RUN_FILE), key=lambda p: len(p.parts)):  # outer folders first
        if not any(path.is_relative_to(run) for run in found):
            found.append(path.parent)
    return sorted(found)


def _records(out: Path, runs: list[Path]) -> list[Path]:
    """The files carried besides the runs: the JSON files of ``out`` and of every folder holding runs, and their
    ``judged/`` folders' (the cached judgements)."""
    holders = sorted({out, *(run.parent for run in runs)})
    return [path for folder in holders for path in [*folder.glob("*.json"), *folder.glob("judged/*.json")]]


def save(out: Path, carried: Path) -> list[str]:
    """Copy ``out``'s judgements, wall times and each run's newest checkpoint into ``carried`` (replaced whole,
    through a temp folder, so a killed save leaves the last one). Returns a line per run."""
    tmp = carried.with_name(carried.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    runs = _runs(out)
    for path in _records(out, runs):
        (tmp / path.relative_to(out)).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, tmp / path.relative_to(out))
    lines = []
    for run in runs:
        name = run.relative_to(out)
        steps, info = checkpoint_steps(run), RunRecord.load(run)
        info.checkpoints = steps[-1:]  # what the carried folder holds
        (tmp / name).mkdir(parents=True)
        info.save(tmp / name)
        if not steps:
            continue
        finished = info.status == "finished"
        skip = shutil.ignore_patterns("*.npz") if finished else None
        shutil.copytree(checkpoint_dir(run, steps[-1]), checkpoint_dir(tmp / name, steps[-1]), ignore=skip)
        lines.append(f"{name}: checkpoint {steps[-1]}{' (finished)' if finished else ''}")
    old = carried.with_name(carried.name + ".old")
    if carried.exists():
        carried.rename(old)
    tmp.rename(carried)
    shutil.rmtree(old, ignore_errors=True)
    return lines


def restore(carried: Path, out: Path) -> list[str]:
    """Copy into ``out`` every carried judgement and run that ``out`` does not hold. Returns a line per run."""
    if not carried.is_dir():
        return []
    out.mkdir(parents=True, exist_ok=True)
    runs = _runs(carried)
    for path in _records(carried, runs):
        target = out / path.relative_to(carried)
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)
    lines = []
    for run in runs:
        target = out / run.relative_to(carried)
        if not target.exists():
            shutil.copytree(run, target)
            lines.append(f"{target}: restored from {run} (checkpoints {checkpoint_steps(run)})")
    return lines
