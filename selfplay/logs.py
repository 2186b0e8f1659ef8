"""Per-policy training logs: SB3's logger writing progress.csv and TensorBoard, resumable."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat

ENV_STEPS_KEY = "time/env_steps"
"""Column of progress.csv with the run's env steps (the x axis of every curve)."""


class ResumableCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV writer, but continuing an existing file instead of truncating it.

    SB3 opens progress.csv with mode "w+", which would wipe a resumed run's
    history; this opens it "r+" and picks up its header.
    """

    def __init__(self, filename: str):
        path = Path(filename)
        if not path.exists() or path.stat().st_size == 0:
            super().__init__(filename)
            return
        self.file = open(filename, "r+")
        header = self.file.readline().rstrip("\n")
        self.keys = header.split(",") if header else []
        self.separator, self.quotechar = ",", '"'
        self.file.seek(0, 2)


def truncate_progress(path: Path, env_steps: int) -> None:
    """Drop rows logged after ``env_steps`` (work lost since the checkpoint a run resumes from)."""
    if not path.exists() or path.stat().st_size == 0:
        return
    df = pd.read_csv(path)
    if ENV_STEPS_KEY in df:
        df[df[ENV_STEPS_KEY] <= env_steps].to_csv(path, index=False)


def policy_logger(folder: Path, tensorboard: bool = True) -> Logger:
    folder.mkdir(parents=True, exist_ok=True)
    formats = [ResumableCSVOutputFormat(str(folder / "progress.csv"))]
    if tensorboard:
        formats.append(TensorBoardOutputFormat(str(folder)))
    return Logger(folder=str(folder), output_formats=formats)
