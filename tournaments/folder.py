"""A tournament folder: what ``selfplay tournament`` writes and a report reads back.

::

    runs/tournament_ENV/
      tournament.json               TournamentRecord: the settings, the game count, the warnings
      matches_<id>.jsonl            the match table (:mod:`tournaments.store`), every game ever played here
      matches.csv                   the games this tournament's ratings rest on
      ratings.csv                   one row per player (:func:`tournaments.tournament.rate`)
      crossplay.csv, crossplay.png  mean score, row player against column player
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import pandas as pd

from selfplay.atomic import write_atomic
from selfplay.errors import UsageError
from selfplay.run import write_json
from tournaments.score_matrix import plot_score_matrix

TOURNAMENT_FILE = "tournament.json"
TABLES = ("ratings.csv", "crossplay.csv", "matches.csv")


@dataclass
class TournamentRecord:
    """``tournament.json``: the tournament's id, its settings, how many games it rated and its warnings."""

    id: str
    """:func:`tournaments.matches.tournament_id`: the match table's name, shared by tournaments of one setup."""
    env: str
    env_id: str
    runs: list[str]
    checkpoints: str
    anchors: list[str]
    cars: int
    seeds: int
    anchor_seeds: int
    base_seed: int
    stochastic: bool
    rounds: int
    k: float
    initial: float
    anchor: tuple[str, float] | None
    bootstrap: int
    games: int
    """Games the ratings rest on."""
    warnings: list[str] = field(default_factory=list)

    def save(self, folder: Path) -> None:
        """Write ``folder/tournament.json`` atomically.

        :param folder: the tournament folder, made if missing
        """
        write_json(Path(folder) / TOURNAMENT_FILE, asdict(self))

    @classmethod
    def load(cls, folder: Path) -> TournamentRecord:
        """``folder/tournament.json``; a one-line UsageError if it is missing or not a tournament record.

        :param folder: the tournament folder; fields the file lacks take their defaults
        """
        path = Path(folder) / TOURNAMENT_FILE
        try:
            data = json.loads(path.read_text())
            return cls(**{f.name: data[f.name] for f in fields(cls) if f.name in data})
        except FileNotFoundError:
            raise UsageError(f"{folder} is not a tournament folder (no {TOURNAMENT_FILE})") from None
        except (OSError, UnicodeDecodeError, ValueError, TypeError) as e:
            raise UsageError(f"{path} is not a tournament record: {e}") from None


@dataclass
class Tournament:
    """A tournament's outcome: what :func:`tournaments.tournament.run_tournament` returns and
    :meth:`load` reads back from its folder."""

    folder: Path
    matches: pd.DataFrame
    """The games rated: one row per game (columns of the match table)."""
    ratings: pd.DataFrame
    """One row per player, best first (:func:`tournaments.tournament.rate`)."""
    crossplay: pd.DataFrame
    warnings: list[str] = field(default_factory=list)
    played: int = 0
    """Games played by the call that produced it (0 when loaded)."""
    reused: int = 0
    """Games found in the match table from an earlier call."""
    record: TournamentRecord | None = None
    """tournament.json (None for ratings not yet written to a folder)."""

    def save(self, env_name: str, record: TournamentRecord) -> None:
        """Write the tables, the cross-play figure (titled with ``env_name``) and then ``record``, each atomically;
        tournament.json last, so a folder that has it has the rest.

        :param env_name: the game's registry name, e.g. ``lander``
        :param record: what goes to tournament.json (:func:`record_of`); kept as :attr:`record` once written
        """
        out = self.folder
        write_atomic(out / "ratings.csv", lambda tmp: self.ratings.to_csv(tmp, index=False))
        write_atomic(out / "crossplay.csv", lambda tmp: self.crossplay.to_csv(tmp))
        write_atomic(out / "matches.csv", lambda tmp: self.matches.to_csv(tmp, index=False))
        plot_score_matrix(self.crossplay, out / "crossplay.png", crossplay_title(env_name))
        record.save(out)
        self.record = record

    @classmethod
    def load(cls, folder: Path, run_dirs: Sequence[Path] = ()) -> Tournament:
        """Read ``folder``; UsageError unless it is a tournament folder that rated every one of ``run_dirs``.

        :param folder: the tournament folder (``runs/tournament_ENV`` by default)
        :param run_dirs: run folders it must have rated, compared as resolved paths; empty: any tournament will do
        """
        folder = Path(folder)
        missing = [n for n in (TOURNAMENT_FILE, *TABLES) if not (folder / n).exists()]
        if missing:
            raise UsageError(f"{folder} is not a tournament folder (missing {', '.join(missing)})")
        record = TournamentRecord.load(folder)
        try:
            ratings = pd.read_csv(folder / "ratings.csv")
            crossplay = pd.read_csv(folder / "crossplay.csv", index_col=0)
            matches = pd.read_csv(folder / "matches.csv")
        except (OSError, ValueError) as e:
            raise UsageError(f"{folder}: unreadable tournament files ({e})") from None
        rated = {Path(r).resolve() for r in ratings["run"].dropna() if str(r)}
        absent = [str(r) for r in run_dirs if Path(r).resolve() not in rated]
        if absent:
            raise UsageError(f"tournament {folder} does not match the runs: it did not rate {', '.join(absent)}")
        return cls(folder, matches, ratings, crossplay, list(record.warnings), record=record)


def crossplay_title(env_name: str) -> str:
    """The title of a game's cross-play heatmap: mean score, row player against column player.

    :param env_name: the game's registry name, e.g. ``lander``
    """
    return f"{env_name}: mean score, row vs column"


def record_of(tid: str, env: str, env_id: str, cfg: Any, games: int, warnings: list[str]) -> TournamentRecord:
    """The record of tournament ``tid`` on game ``env`` run with ``cfg`` (a
    :class:`tournaments.tournament.TournamentConfig`).

    :param tid: the tournament id (:func:`tournaments.matches.tournament_id`)
    :param env: the game's registry name, e.g. ``lander``
    :param env_id: the game's versioned id, e.g. ``multilander_v0``
    :param cfg: the settings it played and rated with
    :param games: games the ratings rest on
    :param warnings: the rating's warnings (:attr:`Tournament.warnings`)
    """
    return TournamentRecord(
        id=tid,
        env=env,
        env_id=env_id,
        runs=[str(r) for r in cfg.runs],
        checkpoints=cfg.checkpoints,
        anchors=list(cfg.anchors),
        cars=cfg.cars,
        seeds=cfg.seeds,
        anchor_seeds=cfg.anchor_seeds,
        base_seed=cfg.base_seed,
        stochastic=cfg.stochastic,
        rounds=cfg.rounds,
        k=cfg.k,
        initial=cfg.initial,
        anchor=cfg.anchor,
        bootstrap=cfg.bootstrap,
        games=games,
        warnings=list(warnings),
    )
