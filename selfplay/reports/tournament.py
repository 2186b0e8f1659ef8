"""A tournament folder (``selfplay tournament`` output) read back for a report."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from selfplay.errors import UsageError


@dataclass
class TournamentData:
    folder: Path
    meta: dict
    """tournament.json: rounds, k, seeds, cars, the runs it rated."""
    ratings: pd.DataFrame
    crossplay: pd.DataFrame
    matches: pd.DataFrame


def load_tournament(folder: Path, run_dirs: list[Path]) -> TournamentData:
    """Read ``folder``; UsageError unless it is a tournament that rated every one of ``run_dirs``."""
    folder = Path(folder)
    needed = ("tournament.json", "ratings.csv", "crossplay.csv", "matches.csv")
    missing = [n for n in needed if not (folder / n).exists()]
    if missing:
        raise UsageError(f"{folder} is not a tournament folder (missing {', '.join(missing)})")
    try:
        meta = json.loads((folder / "tournament.json").read_text())
        ratings = pd.read_csv(folder / "ratings.csv")
        crossplay = pd.read_csv(folder / "crossplay.csv", index_col=0)
        matches = pd.read_csv(folder / "matches.csv")
    except (OSError, ValueError) as e:
        raise UsageError(f"{folder}: unreadable tournament files ({e})") from None
    rated = {Path(r).resolve() for r in ratings["run"].dropna() if str(r)}
    absent = [str(r) for r in run_dirs if Path(r).resolve() not in rated]
    if absent:
        raise UsageError(f"tournament {folder} does not match the runs: it did not rate {', '.join(absent)}")
    return TournamentData(folder, meta, ratings, crossplay, matches)


def contender_players(ratings: pd.DataFrame, contenders) -> list[str]:
    """Rated ids of each contender's side at the last checkpoint the tournament rated for it."""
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
    key = "bt" if out["bt"].notna().any() else "elo"
    return out.sort_values(key, ascending=False).reset_index()


def elo_table(data: TournamentData, ranking: pd.DataFrame | None = None) -> pd.DataFrame:
    """Seed 002's Table 1: the Elo parameters, then one Elo rating per paradigm (Metric, Value)."""
    ranking = paradigm_ratings(data.ratings) if ranking is None else ranking
    rows = [
        ("Evaluation Rounds", data.meta.get("rounds")),
        ("Update Rate (k)", data.meta.get("k")),
        ("Episode Length (steps)", round(float(data.matches["steps"].mean()), 1)),
    ]
    for _, r in ranking.iterrows():
        rows.append((f"{r['paradigm']} Elo Rating", round(float(r["elo"]))))
    return pd.DataFrame(rows, columns=["Metric", "Value"])
