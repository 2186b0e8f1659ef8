"""Where a player stands against a game's scripted yardstick: its score against it and how often it does the task.

Beating ``noop`` and ``random`` is not competence. Every game ships a scripted
``heuristic`` (:data:`YARDSTICK`), and its registry entry names the goal that
means the task was done (``EnvEntry.goals``: the lander's descender resting on
the pad at the end, racing's completed lap). :func:`standing` plays a player
against an opponent on ``games`` seeds, each seed once per rotation of the
sides (lander colours, grid slots), greedily, and returns one row per game:
the player's score (1 win, 0.5 draw, 0 loss) and whether each side reached the
goal at the game's end. :func:`summary` reduces such rows to rates with
Wilson intervals over games.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from envs.registry import EnvEntry
from selfplay.run import Player, RunRecord
from tournaments.matches import PolicyCache, plan_matches, play_batched
from tournaments.store import MatchRecord

YARDSTICK = "heuristic"
"""The scripted player every game's competence is judged against."""


def standing(
    player: Player,
    opponent: Player,
    entry: EnvEntry,
    env_options: dict[str, Any],
    games: int,
    base_seed: int = 0,
    device: str = "cpu",
) -> pd.DataFrame:
    """``games`` seeds of ``player`` against ``opponent``, each played once per side rotation: one row per game
    with ``score`` (the player's), ``goal`` and ``opponent_goal`` (the game's goal reached by any seat of each
    side at the end; NaN if the game has none), ``seed``, ``leg``, ``return`` and ``opponent_return``.

    :param player: the player judged: a checkpoint player or a scripted one
    :param opponent: the player it meets, usually the game's :data:`YARDSTICK` (``scripted_player("heuristic")``)
    :param entry: the game's registry entry
    :param env_options: constructor options of the games' env (the rated ones:
        :func:`tournaments.tournament.game_options`)
    :param games: seeds to play; with two sides that is ``2 * games`` games (rows)
    :param base_seed: the seeds are drawn from it (:func:`tournaments.matches.game_seed`), the same for every player
    :param device: torch device the checkpoint policies act on (``cpu``, ``cuda``)
    """
    records = {p.run: RunRecord.load(p.run).policies for p in (player, opponent) if p.run}
    cache = PolicyCache(records, device)
    specs = plan_matches([player, opponent], games, base_seed)
    rows: list[dict[str, Any]] = []

    def ended(game: MatchRecord) -> None:
        mine = game.players.index(player.id)
        goals = game.goals if game.goals is not None else [np.nan, np.nan]
        rows.append(
            {
                "seed": game.seed,
                "leg": game.leg,
                "score": game.score_a if mine == 0 else 1.0 - game.score_a,
                "goal": float(goals[mine]),
                "opponent_goal": float(goals[1 - mine]),
                "return": game.returns[mine],
                "opponent_return": game.returns[1 - mine],
            }
        )

    play_batched(specs, entry, env_options, cache, ended)
    return pd.DataFrame(rows).sort_values(["seed", "leg"], ignore_index=True)


def wilson(successes: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson's 95% score interval for a rate of ``successes`` in ``n`` trials (draws count half a success).

    :param successes: successes among the trials, a float so that a draw can count 0.5
    :param n: trials; 0 gives ``(nan, nan)``
    :param z: the standard normal quantile of the interval's level: 1.96 is 95%, 2.576 is 99%
    :return: ``(low, high)``, clipped to [0, 1]
    """
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # the bounds lie in [0, 1]; float rounding puts the lower one a hair below 0 at p = 0
    return (max(0.0, float(centre - half)), min(1.0, float(centre + half)))


def parity(low: float, high: float) -> str:
    """Where a score's 95% interval [low, high] stands against parity (0.5): above, below or not
    distinguishable from it.

    :param low: the interval's lower bound, e.g. ``score_low`` of :func:`summary`
    :param high: its upper bound
    :return: ``"above"``, ``"below"`` or ``"not distinguishable from"``, to be followed by "parity" in a sentence
    """
    return "above" if low > 0.5 else "below" if high < 0.5 else "not distinguishable from"


def summary(games: pd.DataFrame) -> dict[str, float]:
    """Score, goal rates and their ratio from :func:`standing`'s rows, with Wilson 95% intervals over games.

    :param games: :func:`standing`'s rows (columns ``score``, ``goal``, ``opponent_goal``), one per game
    :return: ``games`` (count), ``score`` with ``score_low`` and ``score_high``, ``goal`` (the player's goal rate)
        with ``goal_low`` and ``goal_high`` (NaN for a game without a goal), ``opponent_goal`` and ``goal_ratio``
        (``goal / opponent_goal``; NaN when the opponent never reached the goal)
    """
    n = len(games)
    score_low, score_high = wilson(float(games["score"].sum()), n)
    goal_rate, their_rate = float(games["goal"].mean()), float(games["opponent_goal"].mean())
    goal_low, goal_high = wilson(float(games["goal"].sum()), n) if goal_rate == goal_rate else (np.nan, np.nan)
    return {
        "games": n,
        "score": float(games["score"].mean()),
        "score_low": score_low,
        "score_high": score_high,
        "goal": goal_rate,
        "goal_low": goal_low,
        "goal_high": goal_high,
        "opponent_goal": their_rate,
        "goal_ratio": goal_rate / their_rate if their_rate > 0 else float("nan"),
    }
