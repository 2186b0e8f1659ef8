"""Per-policy training logs: SB3's logger writing progress.csv and TensorBoard, resumable."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from stable_baselines3.common.logger import KVWriter, Logger, TensorBoardOutputFormat

from selfplay.run import PROGRESS_FILE
from selfplay.sb3_internals import ResumableCSVOutputFormat

ENV_STEPS_KEY = "time/env_steps"
"""Column of progress.csv with the run's env steps (the x axis of every curve)."""


def truncate_progress(path: Path, env_steps: int) -> None:
    """Drop rows logged after ``env_steps`` (work lost since the checkpoint a run resumes from).

    :param path: a policy's ``progress.csv``, rewritten in place; a missing or empty file, or one without a
        ``time/env_steps`` column, is left as it is
    :param env_steps: the env steps of the checkpoint the run resumes from; rows at or before it are kept
    """
    if not path.exists() or path.stat().st_size == 0:
        return
    df = pd.read_csv(path)
    if ENV_STEPS_KEY in df:
        df[df[ENV_STEPS_KEY] <= env_steps].to_csv(path, index=False)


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
