"""``selfplay tournament``: expand runs into players, play what is missing, rate everyone."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd
from rich.console import Console
from rich.table import Table

from envs.registry import EnvEntry, get_env
from selfplay.cluster import check_backend
from selfplay.errors import UsageError
from selfplay.paradigms import check_scripted
from selfplay.progress import Counter
from selfplay.run import Player, scripted_player
from selfplay.space_signatures import space_signature
from tournaments import ratings as R
from tournaments.folder import Tournament, record_of
from tournaments.matches import BATCH, PolicyCache, RayPool, WorkerPool, plan_matches, play_batched, tournament_id
from tournaments.players import RunSet, expand_runs
from tournaments.store import MatchRecord, MatchTable

DEFAULT_SEEDS = 4  # seeds per pairing; each is played twice (sides swapped)


@dataclass(frozen=True)
class TournamentConfig:
    """What ``selfplay tournament`` plays and how it rates: the runs and checkpoints, the anchors, seeds per pairing,
    players per game and the ratings' settings."""

    runs: tuple[Path, ...]
    checkpoints: str = "last"
    """last, all, STEP,STEP,..., or members: the last checkpoint and every frozen member of a league run
    (``RUN/league/PLAYER@STEP``), whose Nash averaging then weighs the league's members."""
    anchors: tuple[str, ...] = ()
    """Scripted players that join as fixed anchors: heuristic, random, noop."""
    learning_only: bool = False
    """Only the runs' sides that learned play (FOT's frozen team stays out)."""
    cars: int = 2
    """Racing: cars per race; above 2 every group of that many players races and the full order is kept."""
    seeds: int = DEFAULT_SEEDS
    """Seeds per pairing, each played with sides swapped."""
    anchor_seeds: int = 0
    """Seeds for each pairing of a run's last checkpoint with an anchor, when more than --seeds (two-player
    games): the games a verdict about an anchor rests on."""
    base_seed: int = 0
    """Base seed of the games and the ratings."""
    stochastic: bool = False
    """Sample actions instead of the greedy ones."""
    workers: int | None = None
    """Worker processes that play the games, at most 32 a chunk (0: this process; unset: one per core when
    there are more than 32 games to play, else this process)."""
    rounds: int = R.ELO_ROUNDS
    """Elo rounds (seed 002: 200)."""
    k: float = R.ELO_K
    """Elo update rate (seed 002: 32)."""
    initial: float = R.ELO_INITIAL
    """Initial Elo rating (seed 002: 0)."""
    anchor: tuple[str, float] | None = None
    """Pin one player's Bradley-Terry rating, e.g. ("random", 0)."""
    bootstrap: int = R.BOOTSTRAP
    """Bootstrap resamples for the 95% intervals."""
    out: Path | None = None
    """Tournament folder (unset: runs/tournament_ENV)."""

    def validate(self) -> None:
        """A one-line UsageError for an out-of-range setting."""
        if self.anchor_seeds < 0:
            raise UsageError(f"--anchor-seeds must be at least 0, got {self.anchor_seeds}")
        for name, value in (("--seeds", self.seeds), ("--rounds", self.rounds), ("--bootstrap", self.bootstrap)):
            if value <= 0:
                raise UsageError(f"{name} must be positive, got {value}")
        if not 2 <= self.cars <= 4:
            raise UsageError(f"--cars must be 2..4, got {self.cars}")
        if self.workers is not None and self.workers < 0:
            raise UsageError(f"--workers must be >= 0, got {self.workers}")
        if self.k <= 0:
            raise UsageError(f"--k must be positive, got {self.k}")


def run_tournament(
    cfg: TournamentConfig,
    progress: bool = True,
    device: str = "cpu",
    backend: str = "local",
    address: str | None = None,
) -> Tournament:
    """Play ``cfg``'s missing games (policies on torch ``device``; ``backend`` ray: as Ray tasks on the cluster at
    ``address``, see :mod:`selfplay.cluster`), then rate every player from the match table.

    :param cfg: what to play and how to rate it; checked first (:meth:`TournamentConfig.validate`)
    :param progress: show a progress bar of the games played
    :param device: the torch device, already resolved (``cpu``, ``cuda``)
    :param backend: ``local`` (this process, or ``cfg.workers`` worker processes) or ``ray``
    :param address: the Ray cluster's address, with ``backend="ray"`` only; None: the cluster running on this
        machine, else a new local one (:func:`selfplay.cluster.connected`)
    :return: the ratings, also written to the tournament folder (``cfg.out``, by default ``runs/tournament_ENV``)
    """
    cfg.validate()
    check_backend(backend, address)
    players, run_set, entry = _checked_players(cfg)
    env_options = game_options(entry, run_set, cfg.cars, cfg.anchors)
    out = Path(cfg.out) if cfg.out else Path("runs") / f"tournament_{run_set.env}"
    tid = tournament_id(run_set.env_id, cfg.stochastic, cfg.seeds, cfg.base_seed, cfg.cars)
    table = MatchTable(out / f"matches_{tid}.jsonl")
    done = table.keys()
    planned = plan_matches(players, cfg.seeds, cfg.base_seed, cfg.cars, cfg.anchor_seeds)
    specs = [s for s in planned if s.key not in done]
    reused = len(planned) - len(specs)
    cache = PolicyCache(run_set.records, device)
    for p in players:  # load (and so validate) every checkpoint before any game
        for role in p.policies:
            cache.get(p, role)

    workers = cfg.workers if cfg.workers is not None else default_workers(len(specs))
    pool: WorkerPool | RayPool | contextlib.nullcontext = contextlib.nullcontext()
    if backend == "ray" and specs:
        pool = RayPool(cache, address)
    elif workers > 0 and specs:
        pool = WorkerPool(cache, workers)
    with pool, Counter("tournament", len(specs), "games", enabled=progress) as bar:

        def on_result(record: MatchRecord) -> None:
            table.append(dataclasses.replace(record, tournament=tid))
            bar.advance()

        if isinstance(pool, WorkerPool | RayPool):
            pool.play(specs, entry, env_options, on_result, cfg.stochastic)
        elif specs:
            play_batched(specs, entry, env_options, cache, on_result, cfg.stochastic)
    planned_keys = {s.key for s in planned}
    games = table.frame()
    games = games[games["game"].isin(planned_keys)]
    result = rate(games, players, cfg, orders=bool(entry.players_option))
    result.folder, result.played, result.reused = out, len(specs), reused
    result.save(entry.name, record_of(tid, run_set.env, run_set.env_id, cfg, len(games), result.warnings))
    return result


def default_workers(games: int) -> int:
    """One worker per core for more games than one batch, else none (a worker pays off only with games to split).

    :param games: games left to play
    :return: the CPU cores this process may run on, or 0: play in this process
    """
    return len(os.sched_getaffinity(0)) if games > BATCH and len(os.sched_getaffinity(0)) > 1 else 0


def _checked_players(cfg: TournamentConfig) -> tuple[list[Player], RunSet, EnvEntry]:
    """The tournament's players (every checkpoint asked for, then the anchors), what its runs share and its game."""
    players, run_set = expand_runs(list(cfg.runs), cfg.checkpoints, cfg.learning_only)
    if len(set(cfg.anchors)) < len(cfg.anchors):
        raise UsageError(f"--anchors names a player twice: {' '.join(cfg.anchors)}")
    players += [scripted_player(name) for name in cfg.anchors]
    if len(players) < 2:
        raise UsageError("a tournament needs at least two players (add runs, --checkpoints all, or --anchors)")
    entry = get_env(run_set.env)
    if cfg.cars != 2 and not entry.players_option:
        raise UsageError(f"--cars is for games of any number of players; {run_set.env} games have two sides")
    if cfg.cars > len(players):
        raise UsageError(f"--cars {cfg.cars} needs at least {cfg.cars} players, got {len(players)}")
    return players, run_set, entry


def game_options(entry, run_set: RunSet, cars: int = 2, scripted: tuple[str, ...] = ()) -> dict[str, Any]:
    """Options of the games the runs' policies meet in: ``cars`` players, no solo-car layout.

    UsageError if the policies observe a different shape than these games give,
    or a ``scripted`` player cannot play them.

    :param entry: the game's registry entry
    :param run_set: what the runs share; the options start from the first run's, less its training-only ones
    :param cars: players per game, set as ``entry.players_option`` (racing: ``num_cars``) where the game has one;
        ignored otherwise
    :param scripted: names of the scripted players (anchors) that will play these games
    :return: the keyword options of ``entry.make``
    """
    env_options = entry.rated_options(run_set.env_options)  # scored on the game's own reward (lander: net)
    if entry.players_option:
        env_options[entry.players_option] = cars
    probe = entry.make(**env_options)
    for name in scripted:
        check_scripted(entry, probe, name)
    game_space = probe.observation_space(probe.possible_agents[0])
    actions = {entry.role(seat): space_signature(probe.action_space(seat)) for seat in probe.possible_agents}
    for record in (r for recs in run_set.records.values() for r in recs.values()):
        if record.observation_space["shape"] != list(game_space.shape):
            raise UsageError(
                f"policies observe shape {record.observation_space['shape']}, these games give {list(game_space.shape)}"
                + (
                    f"; for {cars}-player games train with --set env_options.{entry.field_option}={cars}"
                    if entry.field_option
                    else ""
                )
            )
        if record.action_space != actions.get(record.role, record.action_space):
            raise UsageError(
                f"{record.role} policies act in {_brief(record.action_space)}, these games take "
                f"{_brief(actions[record.role])}: the run is from another version of the game"
            )
    return env_options


def _brief(sig: dict[str, Any]) -> str:
    """A space signature as one short phrase, e.g. ``Box [-1, 0, 0]..[1, 1, 1]``."""
    if sig["type"] == "Box":
        return f"Box {_numbers(sig['low'])}..{_numbers(sig['high'])}"
    return f"{sig['type']}({sig.get('n', '')})"


def _numbers(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:g}" for v in values) + "]"


def rate(games: pd.DataFrame, players: list[Player], cfg: TournamentConfig, orders: bool = False) -> Tournament:
    """Every rating and table from the games: a pure function of the match table.

    :param games: match-table rows of the games to rate (:meth:`~tournaments.store.MatchTable.frame`), in any order
    :param players: every player of the tournament, rated or not (a player without games gets NaN ratings)
    :param cfg: the ratings' settings: Elo's ``rounds``, ``k`` and ``initial``, Bradley-Terry's ``anchor`` and
        ``bootstrap``; ``base_seed`` seeds Elo and the bootstrap
    :param orders: also rate the finishing orders with Plackett-Luce (games of any number of players: racing)
    :return: the games, the ratings (best first by :func:`~tournaments.ratings.headline_rating`), the cross-play
        table and the warnings; ``folder``, ``played`` and ``reused`` are left for the caller to set
    """
    warnings: list[str] = []
    # Elo's passes and Plackett-Luce are online and the bootstrap resamples rows by position: rate the games
    # in key order, so ratings are a function of the set of games, not of the order in which they finished.
    races = games = games.sort_values("game", kind="stable").reset_index(drop=True)
    games = R.pairwise(games)
    index = [p.id for p in players]
    frame = pd.DataFrame(
        {
            "player": index,
            "run": [p.run for p in players],
            "paradigm": [p.paradigm for p in players],
            "checkpoint_step": [p.step for p in players],
        }
    ).set_index("player")
    frame["elo"] = R.elo(games, cfg.rounds, cfg.k, cfg.initial, np.random.default_rng(cfg.base_seed)).reindex(index)
    try:
        frame["bt"] = R.bradley_terry(games, anchor=cfg.anchor).reindex(index)
        ci = R.bootstrap_bradley_terry(
            games, anchor=cfg.anchor, n=cfg.bootstrap, rng=np.random.default_rng(cfg.base_seed)
        )
        frame = frame.join(ci)
    except R.DisconnectedError as e:
        warnings.append(str(e))
        frame["bt"], frame["ci_low"], frame["ci_high"] = np.nan, np.nan, np.nan
    except ValueError as e:
        raise UsageError(str(e)) from None
    cross = R.crossplay(games).reindex(index=index, columns=index)
    frame = frame.join(R.nash_averaging(cross))
    if orders:  # games of any number of players (racing): Plackett-Luce over the finishing orders (openskill)
        frame = frame.join(R.plackett_luce(races))
    long = pd.concat(
        [
            games[["player_a", "score_a"]].rename(columns={"player_a": "p", "score_a": "s"}),
            games[["player_b", "score_a"]]
            .assign(score_a=lambda d: 1 - d["score_a"])
            .rename(columns={"player_b": "p", "score_a": "s"}),
        ]
    )
    frame["games"] = long.groupby("p")["s"].size().reindex(index).fillna(0).astype(int)
    frame["win_rate"] = long.groupby("p")["s"].mean().reindex(index)
    frame = frame.sort_values(R.headline_rating(frame), ascending=False)
    for group, shared in identical_players(races, players):
        warnings.append(identical_warning(group, shared))
    return Tournament(Path("."), races, frame.reset_index(), cross, warnings)


Outcome = tuple[float, ...]
"""One game as one player saw it: its own result, each opponent's (by id), the length."""


def _seat_results(row: dict[str, Any]) -> tuple[list[str], list[tuple[float, ...]]]:
    """The players of a match-table row in order and each one's result: place, the game's other per-player
    fields (racing: finish step, progress, grid slot) and return."""
    ids, places = R.finishes(SimpleNamespace(**row))
    returns = row["returns"] if isinstance(row.get("returns"), list) else [row["return_a"], row["return_b"]]
    extra = [
        v
        for k, v in sorted(row.items())
        if isinstance(v, list) and len(v) == len(ids) and k not in ("players", "places", "returns", "paradigms")
    ]
    columns = [places, *extra, returns]
    return ids, [tuple(float(c[i]) for c in columns) for i in range(len(ids))]


def _plays(games: pd.DataFrame) -> dict[str, dict[tuple, Outcome]]:
    """player -> {(seed, its side, the opponents and their sides): how the game ended for everyone}.

    Leg l puts player i on side (i + l) mod n (colour, grid slot), so the key
    lines up the games two players played from the same side against the
    same opponents on the same seed.
    """
    plays: dict[str, dict[tuple, Outcome]] = {}
    for row in games.to_dict("records"):
        ids, results = _seat_results(row)
        n, leg = len(ids), int(row["leg"])
        sides = [(i + leg) % n for i in range(n)]
        for i, player in enumerate(ids):
            others = sorted(((ids[j], sides[j], results[j]) for j in range(n) if j != i), key=lambda o: o[:2])
            key = (int(row["seed"]), sides[i], tuple(o[:2] for o in others))
            plays.setdefault(player, {})[key] = (*results[i], *(x for o in others for x in o[2]), float(row["steps"]))
    return plays


def _same_play(a: dict[tuple, Outcome], b: dict[tuple, Outcome]) -> int:
    """How many games ``a`` and ``b`` share if every one of them ended the same (to float noise), else 0."""
    shared = a.keys() & b.keys()
    same = all(
        len(a[k]) == len(b[k]) and all(math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-9) for x, y in zip(a[k], b[k]))
        for k in shared
    )
    return len(shared) if same else 0


def identical_players(games: pd.DataFrame, players: list[Player]) -> list[tuple[list[str], int]]:
    """Checkpoints of one run and side that play identically, with how many games the evidence covers.

    Two checkpoints play identically when they share at least one game (same
    seed, same side, the same opponents on the same sides) and every shared
    game ended the same for everyone in it: scores or places, finish steps,
    progress, every player's return and the game's length. Games against each
    other have no counterpart and do not count.

    :param games: match-table rows (:meth:`~tournaments.store.MatchTable.frame`), of two-player games or races
    :param players: the tournament's players; scripted ones are never grouped
    :return: ``(ids oldest first, fewest shared games between the first and any other)`` per group of two or more
    """
    if games.empty:
        return []
    plays = _plays(games)
    by_side: dict[tuple[str, str], list[Player]] = {}
    for p in players:
        if not p.is_scripted and p.id in plays:
            by_side.setdefault((p.run, p.side), []).append(p)
    found = []
    for members in by_side.values():
        groups: list[tuple[list[str], list[int]]] = []
        for p in sorted(members, key=lambda p: p.step):
            for ids, shared in groups:
                if n := _same_play(plays[ids[0]], plays[p.id]):
                    ids.append(p.id)
                    shared.append(n)
                    break
            else:
                groups.append(([p.id], []))
        found += [(ids, min(shared)) for ids, shared in groups if len(ids) > 1]
    return found


def identical_warning(ids: list[str], shared: int) -> str:
    """The warning for checkpoints ``ids`` that play identically in every one of the ``shared`` games they have in
    common: they learned nothing distinct.

    :param ids: the group's player ids, oldest first, two or more (as :func:`identical_players` gives them)
    :param shared: the games the evidence covers
    """
    names = ", ".join(ids[:-1]) + f" and {ids[-1]}"
    return (
        f"checkpoints {names} play identically in every game they have in common ({shared} games: same seeds, "
        "sides and opponents, same results): they have not learned distinct behaviour"
    )


def _fmt(column: str, value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3f}" if column in ("nash_skill", "win_rate") else f"{value:.0f}"
    return str(value)


def print_ratings(result: Tournament) -> None:
    """Print the ratings table of a tournament to the terminal (rich).

    :param result: what :func:`run_tournament` returns; its ``folder``, ``played`` and ``reused`` make the title,
        and its warnings go to stderr, one line each
    """
    cols = [
        "player",
        "paradigm",
        "checkpoint_step",
        "elo",
        "bt",
        "ci_low",
        "ci_high",
        "nash_skill",
        "games",
        "win_rate",
    ]
    table = Table(title=f"tournament {result.folder}: {result.played} games played, {result.reused} reused")
    for c in cols:
        table.add_column(c, justify="left" if c in ("player", "paradigm") else "right")
    for _, row in result.ratings.iterrows():
        table.add_row(*(_fmt(c, row[c]) for c in cols))
    console = Console(width=None if sys.stdout.isatty() else 160)  # pipes and CI logs: do not truncate
    console.print(table)
    for w in result.warnings:  # one plain line each, on stderr: never wrapped, never mixed into the table
        print(f"warning: {w}", file=sys.stderr)
