"""Matches between players, many at once: a vector of games and one forward pass per policy per step.

A match is a pairing on a seed, played twice with the sides swapped (lander
colours, racing grid slots). Every game becomes one row of the match table.
"""

from __future__ import annotations

import hashlib
import itertools
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from envs.registry import EnvEntry
from tournaments.checkpoints import load_policy
from tournaments.players import Player

DRAW_TOLERANCE = 1.0  # lander: |net episode reward| below this is a draw
BATCH = 32  # games stepped together by one process


@dataclass(frozen=True)
class MatchSpec:
    a: Player
    b: Player
    seed: int
    leg: int
    """0: ``a`` plays side 0 (red / front grid slot); 1: the sides are swapped."""

    @property
    def key(self) -> str:
        return f"{self.a.id}|{self.b.id}|{self.seed}|{self.leg}"


def game_seed(base_seed: int, index: int) -> int:
    return int(np.random.SeedSequence([base_seed, index]).generate_state(1)[0] % (2**31 - 1))


def plan_matches(players: list[Player], seeds: int, base_seed: int = 0) -> list[MatchSpec]:
    """Every pair of players on the same ``seeds`` seeds, each seed in both legs."""
    specs = []
    for a, b in itertools.combinations(sorted(players, key=lambda p: p.id), 2):
        for s in range(seeds):
            for leg in (0, 1):
                specs.append(MatchSpec(a, b, game_seed(base_seed, s), leg))
    return specs


class PolicyCache:
    """Loads each checkpoint policy once (safely) and shares it between games."""

    def __init__(self, records: dict[str, dict[str, Any]]):
        self.records, self._cache = records, {}

    def get(self, player: Player, role: str):
        key = (player.run, player.step, player.policies[role])
        if key not in self._cache:
            record = self.records[player.run][player.policies[role]]
            self._cache[key] = load_policy(player.zip_for(role), record)
        return self._cache[key]


def seats_of(entry: EnvEntry, env, leg: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Seats of side 0 and side 1 for this leg."""
    sides = list(entry.teams(env).values())
    first, second = sides[0], sides[1]
    return (first, second) if leg == 0 else (second, first)


def _role(seat: str) -> str:
    return seat.split("_", 1)[1] if seat.startswith(("red_", "blue_")) else "car"


class _Game:
    """One game in progress in one slot of the batch."""

    def __init__(self, spec: MatchSpec, env, entry: EnvEntry, cache: PolicyCache, stochastic: bool):
        self.spec, self.env, self.start = spec, env, time.perf_counter()
        options = {"grid": [0, 1] if spec.leg == 0 else [1, 0]} if entry.name == "racing" else None
        self.obs, _ = env.reset(seed=spec.seed, options=options)
        self.seats_a = tuple(env.possible_agents[:1]) if entry.name == "racing" else seats_of(entry, env, spec.leg)[0]
        self.seats_b = tuple(env.possible_agents[1:2]) if entry.name == "racing" else seats_of(entry, env, spec.leg)[1]
        rng = np.random.default_rng(spec.seed)
        self.drivers: dict[str, Any] = {}
        for player, seats in ((spec.a, self.seats_a), (spec.b, self.seats_b)):
            for seat in seats:
                if player.is_scripted:
                    factory = entry.scripted[player.scripted]
                    self.drivers[seat] = factory(seat, env.observation_space(seat), env.action_space(seat), rng)
                else:
                    self.drivers[seat] = cache.get(player, _role(seat))
        self.returns = dict.fromkeys(env.possible_agents, 0.0)
        self.steps = 0
        self.infos: dict = {}

    def record(self, entry: EnvEntry) -> dict[str, Any]:
        a, b = self.spec.a, self.spec.b
        seat_a, seat_b = self.seats_a[0], self.seats_b[0]
        ret_a, ret_b = self.returns[seat_a], self.returns[seat_b]
        row: dict[str, Any] = {"game": self.spec.key, "seed": self.spec.seed, "leg": self.spec.leg}
        for tag, p, seat in (("a", a, seat_a), ("b", b, seat_b)):
            row |= {f"player_{tag}": p.id, f"run_{tag}": p.run, f"paradigm_{tag}": p.paradigm,
                    f"step_{tag}": p.step, f"side_{tag}": seat.split("_")[0] if entry.name == "lander" else seat}
        if entry.name == "racing":
            ia, ib = self.infos.get(seat_a, {}), self.infos.get(seat_b, {})
            fa, fb = ia.get("finish_step", -1), ib.get("finish_step", -1)
            pa, pb = ia.get("progress", 0.0), ib.get("progress", 0.0)
            if fa >= 0 and (fb < 0 or fa < fb):
                score = 1.0
            elif fb >= 0 and (fa < 0 or fb < fa):
                score = 0.0
            elif fa >= 0:  # both finished on the same step
                score = 0.5
            else:
                score = 1.0 if pa > pb else 0.0 if pb > pa else 0.5
            row |= {"finish_a": fa, "finish_b": fb, "progress_a": pa, "progress_b": pb}
        else:
            net = ret_a  # every agent's net reward is its team's: team a's episode net
            score = 1.0 if net > DRAW_TOLERANCE else 0.0 if net < -DRAW_TOLERANCE else 0.5
        row |= {"return_a": ret_a, "return_b": ret_b, "score_a": score, "steps": self.steps,
                "seconds": round(time.perf_counter() - self.start, 3)}
        return row


def play_batched(
    specs: list[MatchSpec],
    entry: EnvEntry,
    env_options: dict[str, Any],
    cache: PolicyCache,
    on_result: Callable[[dict[str, Any]], None],
    stochastic: bool = False,
    batch: int = BATCH,
) -> None:
    """Play ``specs`` ``batch`` games at a time; policies act once per step for all their seats."""
    queue = deque(specs)
    envs = [entry.make(**env_options) for _ in range(min(batch, len(specs)))]
    games: list[_Game | None] = [None] * len(envs)

    def refill(i: int) -> None:
        games[i] = _Game(queue.popleft(), envs[i], entry, cache, stochastic) if queue else None

    for i in range(len(envs)):
        refill(i)
    while any(g is not None for g in games):
        actions: list[dict] = [{} for _ in games]
        groups: dict[int, tuple[Any, list[tuple[int, str]]]] = {}
        for i, g in enumerate(games):
            if g is None:
                continue
            for seat in g.env.agents:
                driver = g.drivers[seat]
                groups.setdefault(id(driver), (driver, []))[1].append((i, seat))
        for driver, members in groups.values():
            obs = np.stack([games[i].obs[seat] for i, seat in members])
            batch_actions, _ = driver.predict(obs, deterministic=not stochastic)
            for (i, seat), action in zip(members, batch_actions):
                actions[i][seat] = action
        for i, g in enumerate(games):
            if g is None:
                continue
            g.obs, rewards, _, _, infos = g.env.step(actions[i])
            g.steps += 1
            for seat, r in rewards.items():
                g.returns[seat] += r
            g.infos = infos
            if not g.env.agents:
                on_result(g.record(entry))
                refill(i)


def play_naive(specs, entry, env_options, cache, on_result, stochastic: bool = False) -> None:
    """The baseline: one game at a time, one ``predict`` per seat per step (for the benchmark)."""
    env = entry.make(**env_options)
    for spec in specs:
        g = _Game(spec, env, entry, cache, stochastic)
        while env.agents:
            actions = {s: g.drivers[s].predict(g.obs[s], deterministic=not stochastic)[0] for s in env.agents}
            g.obs, rewards, _, _, g.infos = env.step(actions)
            g.steps += 1
            for seat, r in rewards.items():
                g.returns[seat] += r
        on_result(g.record(entry))


def _worker(args) -> list[dict[str, Any]]:
    specs, env_name, env_options, records, stochastic = args
    import torch

    from envs.registry import get_env

    torch.set_num_threads(1)
    rows: list[dict[str, Any]] = []
    play_batched(specs, get_env(env_name), env_options, PolicyCache(records), rows.append, stochastic)
    return rows


def play_in_workers(specs, entry, env_options, records, on_result, stochastic: bool, workers: int) -> None:
    """Split the games over ``workers`` processes; rows come back a chunk at a time."""
    import multiprocessing as mp

    chunks = [specs[i : i + BATCH] for i in range(0, len(specs), BATCH)]
    with mp.get_context("forkserver").Pool(workers) as pool:
        for rows in pool.imap_unordered(_worker, [(c, entry.name, env_options, records, stochastic) for c in chunks]):
            for row in rows:
                on_result(row)


def tournament_id(env_id: str, stochastic: bool, seeds: int, base_seed: int) -> str:
    text = f"{env_id}|{'stochastic' if stochastic else 'deterministic'}|{seeds}|{base_seed}"
    return hashlib.sha1(text.encode()).hexdigest()[:10]
