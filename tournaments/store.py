"""The match table: one JSON line per game (a :class:`MatchRecord`), appended and fsynced as games finish.

It is the single source of truth: ratings and tables are pure functions of
``MatchTable.frame()``. A run killed mid-write leaves at most a torn last
line, which is dropped on the next open, so no game is lost or counted twice.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from tournaments.ratings import PLACES_OF_SCORE, pair_score

ENVELOPE = ("game", "seed", "leg", "steps", "seconds", "players", "places", "goals", "returns", "paradigms")
PAIR_FIELDS = ("player", "run", "paradigm", "step", "side")
"""Two-player games also write these per player as flat columns (``player_a``, ``run_b``, ...)."""
PAIR_RESULTS = ("return_a", "return_b", "score_a")
TOURNAMENT = "tournament"


@dataclass
class MatchRecord:
    """One game: who played it from where, and how it ended.

    On disk (:meth:`to_json`) a two-player game spells its players out as flat columns, ``player_a`` ...
    ``side_b``, ``return_a``, ``return_b`` and ``score_a`` (what the ratings read), and an N-player race keeps
    lists (``returns``, ``paradigms``); the game's own result fields and the reset options it was played under
    sit beside them at the top level.
    """

    game: str
    """The game's key (:attr:`tournaments.matches.MatchSpec.key`): the same game always has the same key."""
    seed: int
    leg: int
    """Side rotation: leg l puts player i on side (i + l) mod n."""
    steps: int
    seconds: float
    players: list[str]
    """Player ids in match order (not side order)."""
    places: list[int]
    """1 = best, shared in a draw."""
    returns: list[float]
    """Each player's return (its first seat's)."""
    paradigms: list[str]
    result: dict[str, Any] = field(default_factory=dict)
    """The game's own result fields besides the places (racing: per-car finish step and progress) and the reset
    options the game was played under (racing: the grid)."""
    goals: list[bool] | None = None
    """Per player: the game's task done at the end by any of its seats (lander: landed); None if it has none."""
    runs: list[str] = field(default_factory=list)
    """Two-player games: each player's run folder ("" scripted), checkpoint step (-1) and side."""
    checkpoint_steps: list[int] = field(default_factory=list)
    sides: list[str] = field(default_factory=list)
    tournament: str = ""
    """The tournament id that played it (tables written by ``selfplay tournament``)."""

    @property
    def score_a(self) -> float:
        """Two-player games: the first player's score, 1 / 0.5 / 0."""
        return pair_score(*self.places)

    def to_json(self) -> dict[str, Any]:
        """The record as one line of the match table (the format :meth:`from_json` reads back)."""
        row: dict[str, Any] = {k: getattr(self, k) for k in ("game", "seed", "leg", "steps", "seconds", "players")}
        row |= {"places": self.places} | self.result
        if self.goals is not None:
            row["goals"] = self.goals
        if len(self.players) == 2:
            for i, tag in enumerate("ab"):
                values: tuple[list[Any], ...] = (
                    self.players,
                    self.runs,
                    self.paradigms,
                    self.checkpoint_steps,
                    self.sides,
                )
                row |= {f"{name}_{tag}": column[i] for name, column in zip(PAIR_FIELDS, values) if column}
            row |= {"return_a": self.returns[0], "return_b": self.returns[1], "score_a": self.score_a}
        else:
            row |= {"returns": self.returns, "paradigms": self.paradigms}
        return row | ({TOURNAMENT: self.tournament} if self.tournament else {})

    @classmethod
    def from_json(cls, row: dict[str, Any]) -> MatchRecord:
        """A table row, including rows of tables written before games recorded places (given by score_a).

        :param row: one line of the match table, parsed (:meth:`to_json`'s dict or an older table's)
        """
        pair = "player_a" in row
        players = row.get("players") or [row["player_a"], row["player_b"]]
        places = row.get("places") or PLACES_OF_SCORE[row["score_a"]]
        column: dict[str, list[Any]] = {n: [row.get(f"{n}_{t}") for t in "ab"] if pair else [] for n in PAIR_FIELDS}
        known = {*ENVELOPE, TOURNAMENT, *PAIR_RESULTS, *(f"{n}_{t}" for n in PAIR_FIELDS for t in "ab")}
        return cls(
            game=row["game"],
            seed=row["seed"],
            leg=row["leg"],
            steps=row["steps"],
            seconds=row.get("seconds", 0.0),
            players=list(players),
            places=list(places),
            returns=[row["return_a"], row["return_b"]] if pair else list(row["returns"]),
            paradigms=column["paradigm"] if pair else list(row.get("paradigms", [])),
            result={k: v for k, v in row.items() if k not in known},
            goals=row.get("goals"),
            runs=column["run"],
            checkpoint_steps=column["step"],
            sides=column["side"],
            tournament=row.get(TOURNAMENT, ""),
        )


class MatchTable:
    """A match table file: its records in the order they were appended.

    :param path: the ``.jsonl`` file; read if it exists (cutting a torn last line off the file), made by the first
        :meth:`append` otherwise
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.rows: list[MatchRecord] = []
        if self.path.exists():
            self._load()

    def _load(self) -> None:
        data = self.path.read_bytes()
        good = data[: data.rfind(b"\n") + 1]  # a torn last line (killed mid-write) is dropped
        if len(good) != len(data):
            with open(self.path, "r+b") as f:
                f.truncate(len(good))
        for line in good.decode().splitlines():
            if line.strip():
                self.rows.append(MatchRecord.from_json(json.loads(line)))

    def keys(self) -> set[str]:
        """The games already played (their :attr:`MatchSpec.key`)."""
        return {r.game for r in self.rows}

    def append(self, record: MatchRecord) -> None:
        """Add one game to the table, flushed to disk at once (a killed tournament keeps it).

        :param record: the game, written as the line :meth:`MatchRecord.to_json` gives
        """
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(json.dumps(record.to_json()) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.rows.append(record)

    def frame(self) -> pd.DataFrame:
        """One row per record, the columns of :meth:`MatchRecord.to_json`."""
        return records_frame(self.rows)


def records_frame(records: list[MatchRecord]) -> pd.DataFrame:
    """The records as a DataFrame, one row each, the columns of :meth:`MatchRecord.to_json`.

    :param records: the games, in the order of the rows
    """
    return pd.DataFrame([r.to_json() for r in records])
