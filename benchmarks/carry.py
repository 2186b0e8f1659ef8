"""Carry a long benchmark over machines that keep nothing but the repository between sessions.

A benchmark whose budget outlasts one sitting (the competence benchmark's 5M env steps from scratch) resumes
its runs from their restart points, but only where ``runs/`` survives. On a fresh clone it does not. So
:func:`save` copies what the benchmark needs to go on into a folder that is committed
(``benchmarks/carried/NAME/``), and no more, since every clone pays for it forever: every folder's cached
judgements as one table (``judged.jsonl``, a line a judgement, sorted by name), its other JSON files (wall
times, records), and per run its ``run.json`` and, where a resume or another run needs it, its newest
checkpoint: an unfinished run's (its rollouts in progress included), and a finished run's that another run of
the benchmark starts from (``--init``: a clone), without the ``.npz`` files only a resume reads. A finished run
that nothing starts from travels as its ``run.json``: its checkpoints live on as their judgements, which is all
the benchmark's tables and figures read. Runs may sit in subfolders (``selfplay exploit``'s learners, in
``exploit/ARM_sSEED/``): every folder that holds runs is carried the same way. :func:`restore` puts back what
``--out`` lacks, never over a run or a judgement already there.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from selfplay.run import RUN_FILE, RunRecord, checkpoint_dir, checkpoint_steps, write_json

CARRIED = Path(__file__).parent / "carried"  # committed: one folder per benchmark


def _runs(out: Path) -> list[Path]:
    """Every run folder under ``out``, at any depth (none inside another run)."""
    found: list[Path] = []
    for path in sorted(out.rglob(RUN_FILE), key=lambda p: len(p.parts)):  # outer folders first
        if not any(path.is_relative_to(run) for run in found):
            found.append(path.parent)
    return sorted(found)


JUDGED = "judged"
"""The folder of a benchmark's cached judgements, one JSON file each, beside the runs they judge."""
TABLE = "judged.jsonl"
"""What a carried folder holds of a ``judged/`` folder: a line ``{"file": NAME, "judgement": {...}}`` per file."""


def _holders(out: Path, runs: list[Path]) -> list[Path]:
    """``out`` and every folder under it that holds runs."""
    return sorted({out, *(run.parent for run in runs)})


def _starts(runs: list[Path]) -> set[str]:
    """The names of the runs another run starts from (its ``--init``), wherever the benchmark's folder was."""
    inits = (RunRecord.load(run).init for run in runs)
    return {Path(init["run"]).name for init in inits if init}


def save(out: Path, carried: Path) -> list[str]:
    """Copy into ``carried`` what going on from ``out`` needs (replaced whole, through a temp folder, so a killed
    save leaves the last one). Returns a line per run."""
    tmp = carried.with_name(carried.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    runs = _runs(out)
    for folder in _holders(out, runs):
        (tmp / folder.relative_to(out)).mkdir(parents=True, exist_ok=True)
        for path in folder.glob("*.json"):
            shutil.copy2(path, tmp / path.relative_to(out))
        judged = sorted((folder / JUDGED).glob("*.json"))
        if judged:
            lines = [json.dumps({"file": p.name, "judgement": json.loads(p.read_text())}) for p in judged]
            (tmp / folder.relative_to(out) / TABLE).write_text("\n".join(lines) + "\n")
    started_from = _starts(runs)
    lines = []
    for run in runs:
        name = run.relative_to(out)
        steps, info = checkpoint_steps(run), RunRecord.load(run)
        finished = info.status == "finished"
        keep = steps[-1:] if steps and (not finished or run.name in started_from) else []
        info.checkpoints = keep  # what the carried folder holds
        (tmp / name).mkdir(parents=True, exist_ok=True)
        info.save(tmp / name)
        if not keep:
            lines.append(f"{name}: run.json only{' (finished; its judgements carried)' if finished else ''}")
            continue
        skip = shutil.ignore_patterns("*.npz") if finished else None
        shutil.copytree(checkpoint_dir(run, keep[0]), checkpoint_dir(tmp / name, keep[0]), ignore=skip)
        lines.append(f"{name}: checkpoint {keep[0]}{' (finished, a start of other runs)' if finished else ''}")
    old = carried.with_name(carried.name + ".old")
    if carried.exists():
        carried.rename(old)
    tmp.rename(carried)
    shutil.rmtree(old, ignore_errors=True)
    return lines


def restore(carried: Path, out: Path) -> list[str]:
    """Copy into ``out`` every carried judgement, record and run that ``out`` does not hold. Returns a line per
    run."""
    if not carried.is_dir():
        return []
    out.mkdir(parents=True, exist_ok=True)
    runs = _runs(carried)
    for folder in _holders(carried, runs):
        target = out / folder.relative_to(carried)
        for path in folder.glob("*.json"):
            if not (target / path.name).exists():
                target.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, target / path.name)
        table = folder / TABLE
        rows = [json.loads(line) for line in table.read_text().splitlines()] if table.exists() else []
        rows += [{"file": p.name, "judgement": json.loads(p.read_text())} for p in (folder / JUDGED).glob("*.json")]
        for row in rows:  # (a folder carried before the table: one file a judgement)
            path = target / JUDGED / row["file"].replace(":", "+")  # (names from before they were Windows' too)
            if not path.exists():
                write_json(path, row["judgement"])
    lines = []
    for run in runs:
        target = out / run.relative_to(carried)
        if not target.exists():
            shutil.copytree(run, target)
            lines.append(f"{target}: restored from {run} (checkpoints {checkpoint_steps(run)})")
    return lines
