"""Racing's report section: lap completion, lap time, finishing places and overtakes per paradigm."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd

from selfplay.commands.reports import figures
from selfplay.commands.reports.document import Section, Table
from selfplay.commands.reports.game_sections import GameInputs


def overtakes(records: pd.DataFrame) -> pd.DataFrame:
    """Overtakes each car made in each episode: (episode, contender, overtakes).

    Car i is ahead of car j while it has reached more tiles; ties keep the
    previous order. An overtake is i going from behind j to ahead of it.

    :param records: racing records table with the ``tiles`` state column; a car is named by its ``contender``
    """
    rows = []
    for episode, d in records.groupby("episode"):
        tiles = d.pivot_table(index="t", columns="contender", values="tiles", aggfunc="max").ffill().fillna(0)
        counts = dict.fromkeys(tiles.columns, 0)
        for a, b in itertools.combinations(tiles.columns, 2):
            sign = np.sign(tiles[a].to_numpy() - tiles[b].to_numpy())
            order = pd.Series(np.where(sign == 0, np.nan, sign)).ffill().dropna().to_numpy()
            changes = np.diff(order)
            counts[a] += int((changes > 0).sum())
            counts[b] += int((changes < 0).sum())
        rows += [{"episode": episode, "contender": c, "overtakes": n} for c, n in counts.items()]
    return pd.DataFrame(rows, columns=["episode", "contender", "overtakes"])


def race_table(episodes: pd.DataFrame, records: pd.DataFrame, step_seconds: float) -> pd.DataFrame:
    """Per (session, group): races, lap completion rate, lap time (s, finishers), place shares, overtakes/race.

    :param episodes: :func:`selfplay.commands.reports.evaluation.episodes_table` of racing records (with
        ``finished`` and ``finish_t``)
    :param records: the racing records those episodes come from (for the overtakes)
    :param step_seconds: seconds of game time per env step, turning steps to finish into a lap time
    """
    table = episodes.merge(overtakes(records), on=["episode", "contender"], how="left")
    places = range(1, int(table["place"].max()) + 1) if len(table) else []
    rows = []
    for (session, group), d in table.groupby(["session", "group"]):
        row = {
            "session": session,
            "group": group,
            "races": len(d),
            "lap_completion": d["finished"].mean(),
            "lap_time_s": (d["finish_t"] + 1).mean() * step_seconds if d["finished"].any() else np.nan,
            "mean_place": d["place"].mean(),
            "overtakes_per_race": d["overtakes"].mean(),
        }
        row |= {f"place_{p}_share": (d["place"] == p).mean() for p in places}
        rows.append(row)
    return pd.DataFrame(rows)


def sections(report: GameInputs) -> list[Section]:
    """Laps, lap times, places and overtakes against the opponent (racing's registry entry names this module:
    ``EnvEntry.report``).

    :param report: what the report evaluated (:class:`~selfplay.commands.reports.game_sections.GameInputs`)
    """
    opponent, yardstick, fig = report.opponent, report.yardstick, report.figures
    table = race_table(
        report.episodes[report.episodes["opponent_group"] == opponent],
        report.records[report.records["opponent_group"] == opponent],
        report.step_seconds,
    )
    table = table[table["group"].isin(report.groups)]
    rc = Section(
        "Races",
        [f"Lap completion, lap time (finishers), finishing places and overtakes per race against {opponent}."],
    )
    rc.tables.append(Table("races", table, "Race statistics per session and paradigm"))
    if not table.empty:
        rc.figures.append(
            (
                f"Lap completion rate and mean place per session against {opponent}",
                figures.metric_by_session(
                    yardstick.assign(lap_completed=yardstick["finished"].astype(float)),
                    ["lap_completed", "place"],
                    fig / "races.png",
                ),
            )
        )
    return [rc]
