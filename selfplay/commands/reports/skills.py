"""What skill policies (seed 001's HSL, :mod:`selfplay.skills`) do with their skills: pure functions over the
records table's ``skill`` column (:mod:`selfplay.commands.reports.evaluation`).

Seed 001 shows its learned skills by name and colour over a game (its Fig. 6); here a report gets each skill's
share of a role's steps, how often they switch, metrics grouped by skill (the game's report module
says which), and how much a skill tells of a tactical label (normalised mutual information; 0: nothing, 1: the
skill is the label).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
import torch
from sklearn.metrics import normalized_mutual_info_score

from selfplay.skills import SkillPolicy

KEYS = ["contender", "group", "role"]


def skill_rows(records: pd.DataFrame) -> pd.DataFrame:
    """The rows of seats driven by a skill policy (``skill`` >= 0), ``skill`` as integers.

    :param records: records table; without a ``skill`` column the result is empty
    """
    if "skill" not in records:
        return records.iloc[:0]
    mine = records[records["skill"].fillna(-1) >= 0]
    return mine.assign(skill=mine["skill"].astype(int))


def skill_shares(records: pd.DataFrame) -> pd.DataFrame:
    """Each skill's share of a role's steps, per contender: ``contender``, ``group``, ``role``, ``skill``,
    ``steps``, ``share`` (summing to 1 per contender and role).

    :param records: records table (rows without skills are ignored)
    """
    mine = skill_rows(records)
    counts = mine.groupby([*KEYS, "skill"]).size().rename("steps").reset_index()
    counts["share"] = counts["steps"] / counts.groupby(KEYS)["steps"].transform("sum")
    return counts


def switches(records: pd.DataFrame) -> pd.DataFrame:
    """How often a role's skill changes: ``contender``, ``group``, ``role``, ``switches_per_100_steps``,
    ``distinct_per_game`` (the skills a seat uses in one game, averaged over games).

    :param records: records table (rows without skills are ignored)
    """
    rows = []
    for key, part in skill_rows(records).groupby(KEYS):
        per_game = part.sort_values("t").groupby(["episode", "seat"])["skill"]
        changes = per_game.apply(lambda s: int((s.to_numpy()[1:] != s.to_numpy()[:-1]).sum())).sum()
        rows.append(
            dict(zip(KEYS, key))
            | {"switches_per_100_steps": 100 * changes / len(part), "distinct_per_game": per_game.nunique().mean()}
        )
    return pd.DataFrame(rows, columns=[*KEYS, "switches_per_100_steps", "distinct_per_game"])


def by_skill(table: pd.DataFrame, metrics: list[str]) -> pd.DataFrame:
    """Means of per-step ``metrics`` per contender, role and skill, with the steps behind each.

    :param table: one row per step with ``contender``, ``group``, ``role``, ``skill`` and the metric columns
        (NaN where a metric does not apply to the row's role)
    :param metrics: the metric columns to average
    """
    grouped = table.groupby([*KEYS, "skill"])
    return grouped[metrics].mean().join(grouped.size().rename("steps")).reset_index()


def skill_label_nmi(records: pd.DataFrame, labels: pd.DataFrame) -> pd.DataFrame:
    """Normalised mutual information between the skill in force and each tactical label, per contender and role:
    ``contender``, ``group``, ``role``, ``label``, ``nmi``, ``steps``, ``positives``.

    :param records: records table (rows without skills are ignored)
    :param labels: bool columns indexed like ``records`` (e.g. the lander's tactical labels)
    """
    mine = skill_rows(records)
    rows = []
    for key, part in mine.groupby(KEYS):
        for label in labels.columns:
            truth = labels.loc[part.index, label].to_numpy(dtype=bool)
            if truth.all() == truth.any() and len(truth):  # one class only: no information either way
                nmi = np.nan
            else:
                nmi = float(normalized_mutual_info_score(truth, part["skill"].to_numpy()))
            rows.append(dict(zip(KEYS, key)) | {"label": label, "nmi": nmi, "steps": len(part)})
            rows[-1]["positives"] = int(truth.sum())
    return pd.DataFrame(rows, columns=[*KEYS, "label", "nmi", "steps", "positives"])


def balanced_accuracy(named: np.ndarray, skills: np.ndarray) -> tuple[float, float]:
    """(the mean over the skills in force of the share of their steps ``named`` right, chance): the accuracy of
    naming the skill that a constant or a random guess cannot inflate where some skills are used far more than
    others (greedy selection), its chance level 1/K for the K skills in force at least once.

    :param named: the skill named at each step
    :param skills: the skill in force at each step
    """
    present = np.unique(skills)
    recalls = [float((named[skills == z] == z).mean()) for z in present]
    return float(np.mean(recalls)), 1 / len(present)


def identifiability(records: pd.DataFrame, policies: Mapping[tuple[str, str], SkillPolicy]) -> pd.DataFrame:
    """How well each skill policy's discriminator ``q(z | o, a)`` names the skill in force from a step's observation
    and action: ``contender``, ``group``, ``role``, ``accuracy`` (balanced over the skills in force:
    :func:`balanced_accuracy`), ``chance`` (1/K, K the skills in force), ``over_chance`` (their ratio), ``skills``
    (K), ``steps``. Box actions are read as recorded (clipped to the Box), where the discriminator trained on the
    unclipped samples. Where the selector chooses by the observation, ``o`` alone tells some of the skill (seed
    001's I(o; z) term): the measure does not part what ``o`` tells from what the action does.

    :param records: records table with observation columns ``obs_*`` and the actions (``action`` or
        ``action_0..``); rows without skills are ignored
    :param policies: (contender, role) -> its skill policy
    """
    mine = skill_rows(records)
    obs_cols = sorted((c for c in mine.columns if c.startswith("obs_")), key=lambda c: int(c[4:]))
    act_cols = ["action"] if "action" in mine else sorted(c for c in mine.columns if c.startswith("action_"))
    rows = []
    for (contender, role), policy in policies.items():
        part = mine[(mine["contender"] == contender) & (mine["role"] == role)]
        if part.empty or not obs_cols:
            continue
        obs = torch.as_tensor(part[obs_cols].to_numpy(np.float32, copy=True)[:, : policy.features_extractor.obs_dim])
        with torch.no_grad():
            logits = policy.discriminator_logits(obs, torch.as_tensor(part[act_cols].to_numpy(copy=True)))
        accuracy, chance = balanced_accuracy(logits.argmax(dim=1).numpy(), part["skill"].to_numpy())
        rows.append(
            {"contender": contender, "group": part["group"].iloc[0], "role": role, "accuracy": accuracy}
            | {"chance": chance, "over_chance": accuracy / chance, "skills": round(1 / chance), "steps": len(part)}
        )
    return pd.DataFrame(rows, columns=[*KEYS, "accuracy", "chance", "over_chance", "skills", "steps"])
