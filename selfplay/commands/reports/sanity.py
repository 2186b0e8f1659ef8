"""Degenerate results a reader must be told about: pure functions over the records table.

Each returns a tidy DataFrame of what it found (empty when nothing is wrong);
the report turns the rows into warnings.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pandas as pd

ONE_ACTION_SHARE = 0.95  # a policy taking one action on at least this share of its steps is flagged
ACTION_DECIMALS = 2  # continuous actions are compared after rounding to this many decimals


def _action_columns(records: pd.DataFrame) -> list[str]:
    return ["action"] if "action" in records else sorted(c for c in records if c.startswith("action_"))


def identical_checkpoints(records: pd.DataFrame) -> pd.DataFrame:
    """Checkpoints of one contender that act identically in every game they both played.

    Games are matched by (opponent, seed, leg), so this reads the games against the
    fixed opponent, which every session plays. Columns: contender, steps (the
    checkpoint steps of one identical group, 2 or more), games.

    :param records: records table (:mod:`~selfplay.commands.reports.evaluation`), usually only the games against
        the fixed opponent; actions are compared after rounding to 6 decimals
    """
    cols = _action_columns(records)
    rows = []
    for contender, d in records.groupby("contender"):
        prints: dict[int, dict[tuple, str]] = {}
        for (step, opp, seed, leg), g in d.groupby(["checkpoint_step", "opponent", "seed", "leg"]):
            g = g.sort_values(["seat", "t"])
            digest = hashlib.sha1(np.round(g[cols].to_numpy(np.float64), 6).tobytes() + g["seat"].str.cat().encode())
            prints.setdefault(int(step), {})[(opp, seed, leg)] = digest.hexdigest()
        groups: list[list[int]] = []
        for step in sorted(prints):
            for group in groups:
                other = prints[group[0]]
                shared = other.keys() & prints[step].keys()
                if shared and all(other[k] == prints[step][k] for k in shared):
                    group.append(step)
                    break
            else:
                groups.append([step])
        rows += [{"contender": contender, "steps": g, "games": len(prints[g[0]])} for g in groups if len(g) > 1]
    return pd.DataFrame(rows, columns=["contender", "steps", "games"])


def dominant_actions(records: pd.DataFrame, threshold: float = ONE_ACTION_SHARE) -> pd.DataFrame:
    """Per (contender, checkpoint_step, role): the most frequent action and its share of steps, where that
    share is at least ``threshold``. Continuous actions count as equal after rounding.

    :param records: records table (:mod:`~selfplay.commands.reports.evaluation`), e.g. the last session's rows
    :param threshold: share of a policy's steps, in (0, 1]; continuous actions are rounded to
        :data:`ACTION_DECIMALS` decimals first
    :return: columns contender, checkpoint_step, role, action (a scalar, or a list for multi-dimensional actions),
        share
    """
    cols = _action_columns(records)
    acts = records[["contender", "checkpoint_step", "role"]].copy()
    acts["a"] = [tuple(r) for r in np.round(records[cols].to_numpy(np.float64), ACTION_DECIMALS)]
    rows = []
    for (contender, step, rl), d in acts.groupby(["contender", "checkpoint_step", "role"]):
        counts = d["a"].value_counts()
        share = counts.iloc[0] / len(d)
        if share >= threshold:
            action = counts.index[0]
            rows.append(
                {
                    "contender": contender,
                    "checkpoint_step": int(step),
                    "role": rl,
                    "action": action[0] if len(action) == 1 else list(action),
                    "share": float(share),
                }
            )
    return pd.DataFrame(rows, columns=["contender", "checkpoint_step", "role", "action", "share"])


def flag_rates(records: pd.DataFrame, flags: list[str]) -> pd.DataFrame:
    """Share of each contender's games in which a boolean state column was true for any of its seats at
    any step. Columns: contender, flag, games (with the flag), total.

    :param records: records table (:mod:`~selfplay.commands.reports.evaluation`)
    :param flags: boolean state columns, e.g. the keys of ``EnvEntry.failures`` or ``EnvEntry.goals``; those not
        in ``records`` are skipped
    """
    rows = []
    for flag in (f for f in flags if f in records):
        per_game = records.groupby(["contender", "episode"])[flag].any()
        for contender, hits in per_game.groupby(level="contender"):
            rows.append({"contender": contender, "flag": flag, "games": int(hits.sum()), "total": len(hits)})
    return pd.DataFrame(rows, columns=["contender", "flag", "games", "total"])
