"""Training curves from the runs' logs (seed 004, Fig. 7; seed 002, Fig. 4)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from selfplay.logs import ENV_STEPS_KEY
from selfplay.run import RunRecord, progress_csv

CURVE_METRICS = {"rollout/ep_rew_mean": "episode_reward", "train/approx_kl": "approx_kl"}
SMOOTHING = 0.6  # TensorBoard's exponential smoothing weight


def smooth(values: np.ndarray, weight: float = SMOOTHING) -> np.ndarray:
    """TensorBoard's debiased exponential moving average; NaNs are skipped (and stay NaN).

    :param values: 1-D series in logged order
    :param weight: smoothing weight in [0, 1): 0 returns ``values`` unchanged, closer to 1 is smoother
    """
    out = np.full(len(values), np.nan)
    last, norm = 0.0, 0.0
    for i, v in enumerate(np.asarray(values, dtype=float)):
        if np.isfinite(v):
            last, norm = last * weight + (1 - weight) * v, norm * weight + (1 - weight)
            out[i] = last / norm
    return out


def training_curves(run_dirs: list[Path], weight: float = SMOOTHING, labels: list[str] | None = None) -> pd.DataFrame:
    """Tidy curves of every policy of every run: one row per (run, policy, logged update, metric).

    ``run`` is the folder name unless ``labels`` names the runs. Columns: run, paradigm, policy, env_steps, phase,
    phase_name, metric (episode_reward, approx_kl), value and smoothed. Policies that never
    updated (frozen) have no rows.

    :param run_dirs: run folders
    :param weight: smoothing weight of the ``smoothed`` column (:func:`smooth`)
    :param labels: one name per run, in the order of ``run_dirs`` (e.g. from
        :func:`~selfplay.commands.reports.report.run_labels`); None: the folder names
    """
    frames = []
    for run_dir, label in zip(run_dirs, labels or [Path(d).name for d in run_dirs]):
        info = RunRecord.load(run_dir)
        for policy in info.policies:
            path = progress_csv(run_dir, policy)
            if not path.exists() or path.stat().st_size == 0:
                continue
            log = pd.read_csv(path)
            if ENV_STEPS_KEY not in log:
                continue
            for column, metric in CURVE_METRICS.items():
                if column not in log:
                    continue
                values = pd.to_numeric(log[column], errors="coerce").to_numpy()
                frames.append(
                    pd.DataFrame(
                        {
                            "run": label,
                            "paradigm": info.paradigm,
                            "policy": policy,
                            "env_steps": log[ENV_STEPS_KEY].to_numpy(),
                            "phase": log.get("run/phase", 0),
                            "phase_name": log.get("run/phase_name", info.paradigm),
                            "metric": metric,
                            "value": values,
                            "smoothed": smooth(values, weight),
                        }
                    )
                )
    columns = ["run", "paradigm", "policy", "env_steps", "phase", "phase_name", "metric", "value", "smoothed"]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)


def phase_boundaries(run_dirs: list[Path], labels: list[str] | None = None) -> pd.DataFrame:
    """Where each run's phases start, from its schedule: run, phase, phase_name, env_steps (> 0 only).

    :param run_dirs: run folders
    :param labels: one name per run, in the order of ``run_dirs``; None: the folder names
    """
    rows = []
    for run_dir, label in zip(run_dirs, labels or [Path(d).name for d in run_dirs]):
        start = 0
        for k, phase in enumerate(RunRecord.load(run_dir).schedule["phases"]):
            if start > 0:
                rows.append({"run": label, "phase": k, "phase_name": phase["name"], "env_steps": start})
            start += int(phase["steps"])
    return pd.DataFrame(rows, columns=["run", "phase", "phase_name", "env_steps"])
