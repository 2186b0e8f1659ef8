"""The table printed at the end of ``selfplay train``."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pandas as pd
from rich.console import Console
from rich.table import Table

from selfplay.run import RunRecord, progress_csv


def training_summary(run_dir: Path) -> pd.DataFrame:
    """One row per policy of the run (frozen ones too, flagged): samples, updates, last mean episode reward and
    approx KL.

    :param run_dir: the run folder (its run.json and ``logs/POLICY/progress.csv``)
    :return: columns policy, frozen, samples, updates, ep_rew_mean, approx_kl; a policy without a log has 0
        samples and updates and NaN reward and KL
    """
    info = RunRecord.load(run_dir)
    rows = []
    for name, record in info.policies.items():
        path = progress_csv(run_dir, name)
        row = {
            "policy": name,
            "frozen": record.frozen,
            "samples": 0,
            "updates": 0,
            "ep_rew_mean": float("nan"),
            "approx_kl": float("nan"),
        }
        if path.exists() and path.stat().st_size:
            df = pd.read_csv(path)
            if len(df):
                last = df.iloc[-1]
                row |= {
                    "samples": int(last.get("time/total_timesteps", 0)),
                    "updates": len(df),
                    "ep_rew_mean": float(df["rollout/ep_rew_mean"].dropna().iloc[-1])
                    if "rollout/ep_rew_mean" in df and df["rollout/ep_rew_mean"].notna().any()
                    else float("nan"),
                    "approx_kl": float(last.get("train/approx_kl", float("nan"))),
                }
        rows.append(row)
    return pd.DataFrame(rows)


def _cell(value, frozen: bool) -> str:
    """A frozen policy never learns: its missing reward and KL read "frozen"; a learner's read "-"."""
    if isinstance(value, float):
        return ("frozen" if frozen else "-") if math.isnan(value) else f"{value:.3g}"
    return str(value)


def print_run_summary(run_dir: Path) -> None:
    """Print a run's training summary (its policies' last logged figures) as a rich table.

    :param run_dir: the run folder
    """
    info = RunRecord.load(run_dir)
    df = training_summary(run_dir)
    table = Table(title=f"{run_dir}: {info.env} / {info.paradigm} ({info.status}, checkpoints {info.checkpoints})")
    for col in df.columns:
        table.add_column(col, justify="right" if df[col].dtype.kind in "if" else "left")
    for _, row in df.iterrows():
        table.add_row(*(_cell(v, row["frozen"]) for v in row))
    Console(width=None if sys.stdout.isatty() else 160).print(table)  # pipes and CI logs: do not truncate
