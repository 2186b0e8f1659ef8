"""Ratings as pure functions of the match table (columns player_a, player_b, score_a).

- :func:`elo`: seed 002's Algorithm 2 (online, order-dependent), seeded.
- :func:`bradley_terry`: order-independent maximum likelihood on the Elo scale,
  with :func:`bootstrap_bradley_terry` for 95% intervals.
- :func:`crossplay` and :func:`nash_averaging` (Balduzzi et al. 2018).
- :func:`plackett_luce` for N-car races (openskill); :func:`pairwise` turns races into pairs.
- :func:`headline_rating`: which of them a ranking leads with.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd

ELO_ROUNDS = 200  # seed 002, Table 1
ELO_K = 32.0
ELO_INITIAL = 0.0
CLOSENESS = 200.0  # Elo points: opponents are drawn with weight exp(-|rating gap| / CLOSENESS)
ELO_SCALE = 400.0 / math.log(10.0)  # natural-log strengths -> Elo points
PRIOR_GAMES = 1.0  # BT: each player also draws this many virtual games against a 0-rated reference
BOOTSTRAP = 200
PLACES_OF_SCORE = {1.0: [1, 2], 0.5: [1, 1], 0.0: [2, 1]}
"""A two-player game's places from the first player's score (rows written before games recorded places)."""


def headline_rating(ratings: pd.DataFrame) -> str:
    """The column a ranking leads with: ``bt`` (Bradley-Terry) where it rated anyone, else ``elo`` (Bradley-Terry
    fails on a disconnected game graph; Elo never does).

    :param ratings: one row per player with an ``elo`` column and maybe ``bt`` (:func:`tournaments.tournament.rate`)
    """
    return "bt" if "bt" in ratings and ratings["bt"].notna().any() else "elo"


def pair_score(place_a: int, place_b: int) -> float:
    """The first player's score from two places: 1 ahead, 0.5 level, 0 behind.

    :param place_a: the first player's place (1 = best)
    :param place_b: the second player's place
    """
    return 1.0 if place_a < place_b else 0.0 if place_a > place_b else 0.5


def finishes(game) -> tuple[list[str], list[int]]:
    """A match-table row's players and places (1 = best, shared in a draw); rows of tables written before games
    recorded places give them from the two-player score.

    :param game: a row with attributes (``DataFrame.itertuples``, :class:`~tournaments.store.MatchRecord`):
        ``players`` and ``places``, or an older row's ``player_a``, ``player_b`` and ``score_a``
    :return: ``(player ids in match order, their places)``
    """
    places = getattr(game, "places", None)
    if isinstance(places, list):
        return list(game.players), places
    return [game.player_a, game.player_b], PLACES_OF_SCORE[game.score_a]


def pairwise(games: pd.DataFrame) -> pd.DataFrame:
    """Two-player rows (player_a, player_b, score_a) for every game; an N-car race gives one row per pair of cars.

    :param games: match-table rows (:meth:`~tournaments.store.MatchTable.frame`)
    """
    rows = []
    for game in games.itertuples(index=False):
        players, places = finishes(game)
        for i, j in itertools.combinations(range(len(players)), 2):
            rows.append({"player_a": players[i], "player_b": players[j], "score_a": pair_score(places[i], places[j])})
    return pd.DataFrame(rows, columns=["player_a", "player_b", "score_a"])


def plackett_luce(games: pd.DataFrame) -> pd.DataFrame:
    """Plackett-Luce ratings of the games' finishing orders through openskill (online, in table order):
    mu, sigma, ordinal.

    :param games: match-table rows with ``players`` and ``places``, rated in row order (sort them for ratings that do
        not depend on the order games finished in)
    :return: columns ``pl_mu``, ``pl_sigma`` and ``pl_ordinal``, indexed by player id
    """
    from openskill.models import PlackettLuce, PlackettLuceRating  # deferred: only races of 3+ cars

    model = PlackettLuce()
    ratings: dict[str, PlackettLuceRating] = {}
    for game in games.itertuples(index=False):
        players, places = finishes(game)
        teams = [[ratings.setdefault(p, model.rating(name=p))] for p in players]
        for p, (new,) in zip(players, model.rate(teams, ranks=list(places))):
            ratings[p] = new
    return pd.DataFrame(
        {
            "pl_mu": {p: r.mu for p, r in ratings.items()},
            "pl_sigma": {p: r.sigma for p, r in ratings.items()},
            "pl_ordinal": {p: r.ordinal() for p, r in ratings.items()},
        }
    )


class DisconnectedError(ValueError):
    """The comparison graph splits into groups that never played each other."""


def expected_score(r_a: float, r_b: float) -> float:
    """Elo's expected score of a against b.

    Seed 002 prints ``(1 + 10^((r_a - r_b)/400))^-1``, which would expect the
    stronger player to lose; this is the standard form it means.

    :param r_a: a's Elo rating
    :param r_b: b's Elo rating
    :return: in (0, 1); 0.5 for equal ratings
    """
    return 1.0 / (1.0 + 10.0 ** ((r_b - r_a) / 400.0))


def elo(
    games: pd.DataFrame,
    rounds: int = ELO_ROUNDS,
    k: float = ELO_K,
    initial: float = ELO_INITIAL,
    rng: np.random.Generator | None = None,
) -> pd.Series:
    """Seed 002's Algorithm 2 over recorded games.

    Each round draws a first player uniformly, an opponent weighted by rating
    closeness among those it has games with, and one of their recorded games
    as the simulated result; both ratings move by ``k * (score - expected)``
    (zero-sum).

    :param games: pairwise rows (``player_a``, ``player_b``, ``score_a``: :func:`pairwise`)
    :param rounds: simulated games, one rating update each (not passes over the table)
    :param k: the update rate: Elo points per unit of ``score - expected``
    :param initial: every player's rating before the first round
    :param rng: draws the players and the games; None: a generator seeded 0, so the same games rate the same
    :return: the rating of every player in ``games``, by id
    """
    rng = rng or np.random.default_rng(0)
    players = sorted(set(games["player_a"]) | set(games["player_b"]))
    ratings = dict.fromkeys(players, float(initial))
    results: dict[tuple[str, str], list[float]] = {}
    for a, b, s in games[["player_a", "player_b", "score_a"]].itertuples(index=False):
        results.setdefault((a, b), []).append(float(s))
        results.setdefault((b, a), []).append(1.0 - float(s))
    opponents = {p: sorted({b for (a, b) in results if a == p}) for p in players}
    active = [p for p in players if opponents[p]]
    for _ in range(rounds if active else 0):
        p1 = active[rng.integers(len(active))]
        cands = opponents[p1]
        gaps = np.array([abs(ratings[p1] - ratings[c]) for c in cands])
        weights = np.exp(-(gaps - gaps.min()) / CLOSENESS)
        p2 = cands[rng.choice(len(cands), p=weights / weights.sum())]
        outcomes = results[(p1, p2)]
        score = outcomes[rng.integers(len(outcomes))]
        delta = k * (score - expected_score(ratings[p1], ratings[p2]))
        ratings[p1] += delta
        ratings[p2] -= delta
    return pd.Series(ratings, name="elo")


def _components(players: list[str], games: pd.DataFrame) -> list[set[str]]:
    parent = {p: p for p in players}

    def find(p):
        while parent[p] != p:
            parent[p] = parent[parent[p]]
            p = parent[p]
        return p

    for a, b in games[["player_a", "player_b"]].itertuples(index=False):
        parent[find(a)] = find(b)
    groups: dict[str, set[str]] = {}
    for p in players:
        groups.setdefault(find(p), set()).add(p)
    return sorted(groups.values(), key=lambda g: sorted(g))


def bradley_terry(
    games: pd.DataFrame,
    anchor: tuple[str, float] | None = None,
    prior_games: float = PRIOR_GAMES,
    iterations: int = 100,
    tol: float = 1e-10,
) -> pd.Series:
    """Bradley-Terry maximum likelihood (Newton's method on the concave log-likelihood), on the Elo scale.

    Draws count half a win to each side. Raises :class:`DisconnectedError` if some players never met the rest.

    :param games: pairwise rows (``player_a``, ``player_b``, ``score_a``: :func:`pairwise`)
    :param anchor: ``(player, rating)``: shift the ratings so that this player has this rating (ValueError if it has
        no games); None: centre them on 0
    :param prior_games: virtual draws of every player against a fixed 0-rated reference, which keep a player who won
        (or lost) everything finite
    :param iterations: Newton steps at most
    :param tol: stop once no natural-log strength moves more than this in a step
    :return: the rating of every player in ``games`` on the Elo scale, by id
    """
    players = sorted(set(games["player_a"]) | set(games["player_b"]))
    comps = _components(players, games)
    if len(comps) > 1:
        raise DisconnectedError("comparison graph is disconnected: " + " | ".join(",".join(sorted(c)) for c in comps))
    idx = {p: i for i, p in enumerate(players)}
    n = len(players)
    wins = np.zeros((n, n))
    for a, b, s in games[["player_a", "player_b", "score_a"]].itertuples(index=False):
        wins[idx[a], idx[b]] += s
        wins[idx[b], idx[a]] += 1.0 - s
    pairs = wins + wins.T
    total_wins = wins.sum(axis=1)
    theta = np.zeros(n)  # log strengths; the log-likelihood is concave, so Newton converges in a few steps
    for _ in range(iterations):
        sig = 1.0 / (1.0 + np.exp(-(theta[:, None] - theta[None, :])))  # P(i beats j)
        prior = 1.0 / (1.0 + np.exp(-theta))  # P(i beats the reference)
        grad = total_wins - (pairs * sig).sum(axis=1) + prior_games / 2 - prior_games * prior
        curv = pairs * sig * (1 - sig)
        hess = curv - np.diag(curv.sum(axis=1) + prior_games * prior * (1 - prior))
        step = np.linalg.solve(hess, grad)
        theta -= step
        if np.max(np.abs(step)) < tol:
            break
    p = np.exp(theta)
    ratings = ELO_SCALE * np.log(p)
    if anchor is not None:
        name, value = anchor
        if name not in idx:
            raise ValueError(f"anchor {name!r} is not a player; players: {players}")
        ratings += value - ratings[idx[name]]
    else:
        ratings -= ratings.mean()
    return pd.Series(ratings, index=players, name="bt")


def bootstrap_bradley_terry(
    games: pd.DataFrame,
    anchor: tuple[str, float] | None = None,
    n: int = BOOTSTRAP,
    rng: np.random.Generator | None = None,
    level: float = 0.95,
) -> pd.DataFrame:
    """Percentile bootstrap over games: columns ci_low, ci_high per player.

    :param games: pairwise rows (:func:`pairwise`), resampled with replacement
    :param anchor: as for :func:`bradley_terry`
    :param n: resamples; those that miss a pairing or the anchor are skipped
    :param rng: draws the resamples; None: a generator seeded 0
    :param level: the intervals' coverage: 0.95 takes the 2.5th and 97.5th percentiles
    """
    rng = rng or np.random.default_rng(0)
    samples = []
    for _ in range(n):
        resampled = games.iloc[rng.integers(len(games), size=len(games))]
        try:
            samples.append(bradley_terry(resampled, anchor=anchor))
        except (DisconnectedError, ValueError):  # a resample may miss a pairing or the anchor
            continue
    frame = pd.DataFrame(samples)
    lo, hi = (1 - level) / 2, 1 - (1 - level) / 2
    return pd.DataFrame({"ci_low": frame.quantile(lo), "ci_high": frame.quantile(hi)})


def crossplay(games: pd.DataFrame) -> pd.DataFrame:
    """Mean score of each row player against each column player (NaN where they never met).

    :param games: pairwise rows (``player_a``, ``player_b``, ``score_a``: :func:`pairwise`)
    :return: square, the same players in sorted order on both axes
    """
    both = pd.concat(
        [
            games[["player_a", "player_b", "score_a"]].rename(
                columns={"player_a": "row", "player_b": "col", "score_a": "score"}
            ),
            games[["player_b", "player_a", "score_a"]]
            .assign(score_a=lambda d: 1.0 - d["score_a"])
            .rename(columns={"player_b": "row", "player_a": "col", "score_a": "score"}),
        ]
    )
    table = both.pivot_table(index="row", columns="col", values="score", aggfunc="mean")
    players = sorted(set(table.index) | set(table.columns))
    return table.reindex(index=players, columns=players)


def nash_averaging(matrix: pd.DataFrame) -> pd.DataFrame:
    """Max-entropy Nash mixture of the zero-sum game ``A = P - 1/2`` and each player's skill ``(A p)_i``.

    Balduzzi et al. 2018, "Re-evaluating evaluation", section 4; pairs that
    never met count as even (0). Solved with scipy's SLSQP: maximise entropy
    subject to ``A p <= 0`` (no player beats the mixture), ``p >= 0``, ``sum p = 1``.

    :param matrix: :func:`crossplay`'s table: the row player's mean score, 0..1, the same players on both axes
    :return: columns ``nash_prob`` (the mixture) and ``nash_skill``, indexed like ``matrix``
    """
    from scipy.optimize import linprog, minimize  # deferred: scipy.optimize is slow to import

    a = matrix.fillna(0.5).to_numpy() - 0.5
    np.fill_diagonal(a, 0.0)
    a = (a - a.T) / 2  # exactly antisymmetric
    n = len(a)
    # A Nash equilibrium first (an LP), as a feasible start for the entropy search.
    lp = linprog(np.zeros(n), A_ub=a, b_ub=np.zeros(n), A_eq=np.ones((1, n)), b_eq=[1.0], bounds=[(0, 1)] * n)
    start = lp.x if lp.success else np.full(n, 1.0 / n)

    def neg_entropy(p):
        q = np.clip(p, 1e-12, 1.0)
        return float(np.sum(q * np.log(q)))

    res = minimize(
        neg_entropy,
        start,
        method="SLSQP",
        bounds=[(0, 1)] * n,
        constraints=[
            {"type": "eq", "fun": lambda p: p.sum() - 1.0},
            {"type": "ineq", "fun": lambda p: -(a @ p) + 1e-9},
        ],
    )
    p = res.x if res.success and np.all(a @ res.x <= 1e-6) else start
    p = np.clip(p, 0, None)
    p /= p.sum()
    return pd.DataFrame({"nash_prob": p, "nash_skill": a @ p}, index=matrix.index)
