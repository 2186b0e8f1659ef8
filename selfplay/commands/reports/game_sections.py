"""A game's own report sections, from the module its registry entry names (``EnvEntry.report``).

Every game gets the report's common sections (inference evaluations, training, ratings). What only makes sense
for one game (the lander's behaviour and representation analyses, racing's laps and overtakes) lives in that
game's report module, whose ``sections(inputs: GameInputs) -> list[Section]`` reads the evaluation as below;
the registry names it by import path, so envs/ imports nothing from here and a new game adds a module of its
own without touching this package (tests/test_third_game.py does).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from envs.registry import EnvEntry
from selfplay.commands.reports.document import Section


@dataclass(frozen=True)
class GameInputs:
    """What a game's report module reads."""

    entry: EnvEntry
    opponent: str
    """The scripted yardstick every judged side plays at every checkpoint."""
    seed: int
    """Seed of the analyses."""
    cands: list[Any]
    """The judged sides (:class:`~selfplay.commands.reports.evaluation.Contender`)."""
    records: pd.DataFrame
    """Every step of every evaluation game (:mod:`selfplay.commands.reports.evaluation`)."""
    episodes: pd.DataFrame
    """One row per judged side per game (:func:`~selfplay.commands.reports.evaluation.episodes_table`)."""
    yardstick: pd.DataFrame
    """The judged sides' episodes against ``opponent``."""
    groups: list[str]
    """The compared groups (paradigms, or runs)."""
    cache: Any
    """The checkpoints' policies (:class:`~tournaments.matches.PolicyCache`)."""
    figures: Path
    """The folder figures go to."""
    step_seconds: float
    """Seconds of game time per env step."""


def game_sections(inputs: GameInputs) -> list[Section]:
    """The sections of the game's report module (none when its entry names none).

    :param inputs: what the report evaluated; ``inputs.entry.report`` names the module (an import path)
    """
    if inputs.entry.report is None:
        return []
    return importlib.import_module(inputs.entry.report).sections(inputs)
