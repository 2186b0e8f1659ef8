"""Per-policy training logs: SB3's logger writing progress.csv and TensorBoard, resumable."""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd
from stable_baselines3.common.logger import KVWriter, Logger, TensorBoardOutputFormat

from selfplay.run import PROGRESS_FILE
from selfplay.sb3_internals import ResumableCSVOutputFormat

ENV_STEPS_KEY = "time/env_steps"
"""Column of progress.csv with the run's env steps (the x axis of every curve)."""


def truncate_progress(path: Path, env_steps: int) -> None:
    """Drop rows logged after ``env_steps`` (work lost since the checkpoint a run resumes from). Logs are not state:
    a damaged line (a torn write, a row of the wrong width, a step that is not a number) never stops a resume; it
    is set aside in ``progress.csv.damaged`` with a one-line warning on stderr.

    :param path: a policy's ``progress.csv``, rewritten in place; a missing or empty file, or one without a
        ``time/env_steps`` column, is left as it is
    :param env_steps: the env steps of the checkpoint the run resumes from; rows at or before it are kept
    """
    if not path.exists() or path.stat().st_size == 0:
        return
    bad: list[list[str]] = []
    try:
        try:
            df = pd.read_csv(path)  # (the parser every intact log is read with, so a resume rewrites it as it was)
        except pd.errors.ParserError:  # a row of the wrong width: the python parser hands each to on_bad_lines
            df = pd.read_csv(path, engine="python", on_bad_lines=lambda line: bad.append(line))
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        aside = path.with_name(path.name + ".damaged")
        path.replace(aside)
        print(f"{path}: unreadable ({type(e).__name__}), set aside as {aside}; the log starts again", file=sys.stderr)
        return
    if ENV_STEPS_KEY not in df:
        return
    steps = pd.to_numeric(df[ENV_STEPS_KEY], errors="coerce")
    broken = df[steps.isna()]
    if bad or len(broken):
        aside = path.with_name(path.name + ".damaged")
        with open(aside, "a") as f:
            f.writelines(",".join(line) + "\n" for line in bad)
        broken.to_csv(aside, mode="a", header=False, index=False)
        print(f"{path}: {len(bad) + len(broken)} damaged log lines set aside in {aside}", file=sys.stderr)
    df[steps.notna() & (steps <= env_steps)].to_csv(path, index=False)


def policy_logger(folder: Path, tensorboard: bool = True) -> Logger:
    """SB3's logger for one policy of a run: ``folder/progress.csv`` (continued on resume) and TensorBoard events.

    :param folder: the policy's log folder, made if missing
    :param tensorboard: also write TensorBoard event files into ``folder``
    """
    folder.mkdir(parents=True, exist_ok=True)
    formats: list[KVWriter] = [ResumableCSVOutputFormat(str(folder / PROGRESS_FILE))]
    if tensorboard:
        formats.append(TensorBoardOutputFormat(str(folder)))
    return Logger(folder=str(folder), output_formats=formats)
