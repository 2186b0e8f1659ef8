"""A tournament's ratings as a report shows them: per contender, per paradigm, seed 002's Table 1."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from tournaments.folder import Tournament
from tournaments.ratings import headline_rating


def contender_players(ratings: pd.DataFrame, contenders) -> list[str]:
    """Rated ids of each contender's side at the last checkpoint the tournament rated for it.

    :param ratings: the tournament's ratings, one row per player (``player``, ``run``, ``checkpoint_step``)
    :param contenders: the report's contenders (:class:`~selfplay.commands.reports.evaluation.Contender`), matched
        to rated players by resolved run folder and side
    :return: one ``RUN@STEP:SIDE`` id per contender the tournament rated (unrated ones are skipped)
    """
    ids = []
    for c in contenders:
        run, side = Path(c.players[0].run).resolve(), c.players[0].side
        mine = ratings[[Path(str(r)).resolve() == run if str(r) else False for r in ratings["run"].fillna("")]]
        mine = mine[mine["player"].str.endswith(f":{side}")]
        if len(mine):
            ids.append(mine.loc[mine["checkpoint_step"].idxmax(), "player"])
    return ids


def paradigm_ratings(ratings: pd.DataFrame, players: list[str] | None = None) -> pd.DataFrame:
    """Per paradigm, the mean ratings of ``players`` (default: every run's last rated checkpoint) and the anchors.

    Columns: paradigm, players, elo (mean), bt (mean), ci_low / ci_high (the
    widest bounds of its players), win_rate; sorted best first.

    :param ratings: the tournament's ratings, one row per player; each scripted anchor becomes a row of its own,
        named by the player
    :param players: rated ids to average (e.g. :func:`contender_players`); None: every player at its run's last
        rated checkpoint, every side of the run
    """
    r = ratings.copy()
    if players is None:
        r["last"] = r.groupby("run")["checkpoint_step"].transform("max")
        keep = r["checkpoint_step"] == r["last"]
    else:
        keep = r["player"].isin(players)
    r = r[keep | (r["paradigm"] == "scripted")]
    r["paradigm"] = np.where(r["paradigm"] == "scripted", r["player"], r["paradigm"])
    out = r.groupby("paradigm").agg(
        players=("player", "size"),
        elo=("elo", "mean"),
        bt=("bt", "mean"),
        ci_low=("ci_low", "min"),
        ci_high=("ci_high", "max"),
        win_rate=("win_rate", "mean"),
    )
    return out.sort_values(headline_rating(out), ascending=False).reset_index()


def elo_table(data: Tournament, ranking: pd.DataFrame | None = None) -> pd.DataFrame:
    """Seed 002's Table 1: the Elo parameters, then one Elo rating per paradigm (Metric, Value).

    :param data: the tournament; its record gives the rounds and k (None without one), its matches the mean
        episode length
    :param ranking: from :func:`paradigm_ratings`; None computes it with the default players
    """
    ranking = paradigm_ratings(data.ratings) if ranking is None else ranking
    rows = [
        ("Evaluation Rounds", data.record.rounds if data.record else None),
        ("Update Rate (k)", data.record.k if data.record else None),
        ("Episode Length (steps, mean)", round(float(data.matches["steps"].mean()), 1)),
    ]
    for _, r in ranking.iterrows():
        rows.append((f"{r['paradigm']} Elo Rating", round(float(r["elo"]))))
    return pd.DataFrame(rows, columns=["Metric", "Value"])
