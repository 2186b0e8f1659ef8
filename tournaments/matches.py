"""Matches between players, many at once: a batch of games and one forward pass per policy per step.

A match is a pairing on a seed, played twice with the sides swapped (lander
colours, racing grid slots). Every game becomes one row of the match table.
The games of a batch are the streams of one :class:`~selfplay.acting.Actors`,
the acting engine training uses too: it keeps what each seat sees (stacked
frames, a LOSI window) and each policy's LSTM state per seat and game, so one
forward pass still serves every game a policy plays in.
"""

from __future__ import annotations

import hashlib
import itertools
import multiprocessing as mp
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import as_completed
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from envs.registry import EnvEntry, get_env
from selfplay.acting import Actors, Cell, Forward
from selfplay.checkpoints import load_policy
from selfplay.cluster import RayExecutor, connected, task_result
from selfplay.learners import unchecked_distributions
from selfplay.processes import worker_context
from selfplay.run import Player, PolicyRecord
from selfplay.skills import SkillActor
from tournaments.store import MatchRecord

BATCH = 32  # games stepped together by one process


@dataclass(frozen=True)
class MatchSpec:
    """One planned game: who plays, on which seed, in which rotation of the sides."""

    players: tuple[Player, ...]
    """Two players (lander teams, racing cars) or, for N-car races, N cars in car order."""
    seed: int
    leg: int
    """Which rotation of the sides: leg l puts player i on side (i + l) mod n (lander colour, grid slot)."""

    @property
    def key(self) -> str:
        """The game's id in the match table: the players' ids, the seed and the leg (a killed tournament skips the games
        whose key it holds)."""
        return "|".join(p.id for p in self.players) + f"|{self.seed}|{self.leg}"

    @property
    def a(self) -> Player:
        """The first player."""
        return self.players[0]

    @property
    def b(self) -> Player:
        """The second player."""
        return self.players[1]


def game_seed(base_seed: int, index: int) -> int:
    """The ``index``-th game seed drawn from ``base_seed`` (the same for every pairing, so pairings are compared on the
    same games).

    :param base_seed: the tournament's or the evaluation's base seed.
    :param index: which seed of the pairing.
    """
    return int(np.random.SeedSequence([base_seed, index]).generate_state(1)[0] % (2**31 - 1))


def plan_matches(
    players: list[Player], seeds: int, base_seed: int = 0, size: int = 2, anchor_seeds: int = 0
) -> list[MatchSpec]:
    """Every group of ``size`` players on the same ``seeds`` seeds, each seed once per rotation of the sides; a
    pair of a run's last checkpoint here and a scripted anchor plays ``anchor_seeds`` seeds when that is more (so
    a verdict about an anchor rests on enough games at the checkpoints it is about).

    :param players: every player of the tournament; groups are formed in order of id, whatever the list's order
    :param seeds: seeds per group, drawn by :func:`game_seed` (the first ``seeds`` are the same for every group)
    :param base_seed: the seed the game seeds are drawn from
    :param size: players per game: 2 for the two-sided games, up to 4 cars per race
    :param anchor_seeds: seeds for a two-player pairing of a run's last checkpoint among ``players`` with a
        scripted player; fewer than ``seeds`` (the default 0) plays ``seeds``
    :return: ``size`` games per seed and group, one per leg, group after group
    """
    last: dict[str, int] = {}
    for p in players:
        if not p.is_scripted:
            last[p.run] = max(last.get(p.run, p.step), p.step)
    specs = []
    for group in itertools.combinations(sorted(players, key=lambda p: p.id), size):
        final_vs_anchor = size == 2 and sum(p.is_scripted for p in group) == 1
        final_vs_anchor = final_vs_anchor and all(p.is_scripted or p.step == last[p.run] for p in group)
        for s in range(max(seeds, anchor_seeds) if final_vs_anchor else seeds):
            for leg in range(size):
                specs.append(MatchSpec(group, game_seed(base_seed, s), leg))
    return specs


class PolicyCache:
    """Loads each checkpoint policy once (safely) and shares it between games; :meth:`frames` says how many
    past steps a policy sees.

    :param records: run folder -> policy name -> its :class:`~selfplay.run.PolicyRecord` (``RunSet.records``): how
        to load each checkpoint
    :param device: the torch device the policies act on, already resolved (``cpu``, ``cuda``)
    """

    def __init__(self, records: dict[str, dict[str, PolicyRecord]], device: str = "cpu"):
        self.records = records
        self.device = device
        """The torch device the policies act on (resolved: cpu or cuda)."""
        self._cache: dict[tuple[str, int, str, str], Any] = {}

    def get(self, player: Player, role: str):
        """The policy of ``player``'s ``role``, loaded from its checkpoint on first use (safely:
        :func:`selfplay.checkpoints.load_policy`) and shared after.

        :param player: a checkpoint player.
        :param role: the role whose policy is wanted (``EnvEntry.role`` of a seat).
        """
        key = (player.run, player.step, player.member, player.policies[role])
        if key not in self._cache:
            self._cache[key] = load_policy(player.zip_for(role), self._record(player, role)).to(self.device)
        return self._cache[key]

    def frames(self, player: Player, role: str) -> int:
        """Past steps the policy sees: stacked frames, or a LOSI policy's window of transitions.

        :param player: a checkpoint player (not a scripted one)
        :param role: the role of the policy (``EnvEntry.role`` of a seat)
        """
        return self._record(player, role).steps_seen

    def _record(self, player: Player, role: str) -> PolicyRecord:
        return self.records[player.run][player.policies[role]]

    def depth(self, specs: list[MatchSpec]) -> int:
        """The most past steps any policy of ``specs`` sees (what their games' :class:`Actors` keep).

        :param specs: planned games; their scripted players see no past steps
        :return: at least 1
        """
        players = {p.id: p for spec in specs for p in spec.players if not p.is_scripted}
        seen = [self.frames(p, role) for p in players.values() for role in p.policies]
        return max([1, *seen])


def _actors(env, n_streams: int, depth: int) -> Actors:
    agents = list(env.possible_agents)
    observation_spaces = {s: env.observation_space(s) for s in agents}
    return Actors(observation_spaces, {s: env.action_space(s) for s in agents}, n_streams, depth)


class Game:
    """One game in progress: stream ``slot`` of the batch's :class:`~selfplay.acting.Actors` (its own, when
    none is given), which keeps what its seats see and who drives them.

    :param spec: the game to play: its players, seed and leg
    :param env: an env of the game (``entry.make(...)``), reset here on ``spec.seed`` and seated for ``spec.leg``
    :param entry: the game's registry entry: seating, scripted players, result
    :param cache: the checkpoint players' policies
    :param stochastic: sample the policies' actions instead of taking the greedy ones
    :param slot: the game's stream in ``actors``; must be 0 without ``actors``
    :param actors: the batch's shared :class:`~selfplay.acting.Actors`; None: the game's own, one stream deep
        enough for its drivers
    """

    def __init__(
        self,
        spec: MatchSpec,
        env,
        entry: EnvEntry,
        cache: PolicyCache,
        stochastic: bool,
        slot: int = 0,
        actors: Actors | None = None,
    ):
        self.spec, self.env, self.entry, self.start = spec, env, entry, time.perf_counter()
        self.seats, self.options = entry.seating(env, len(spec.players), spec.leg)
        self.obs, _ = env.reset(seed=spec.seed, options=self.options)
        self.slot = slot
        rng = np.random.default_rng(spec.seed)
        drivers: dict[str, tuple[Any, int]] = {}
        for player, seats in zip(spec.players, self.seats):
            for seat in seats:
                if player.is_scripted:
                    space = env.observation_space(seat), env.action_space(seat)
                    drivers[seat] = (entry.scripted[player.scripted](seat, *space, rng), 0)
                else:
                    drivers[seat] = (cache.get(player, entry.role(seat)), cache.frames(player, entry.role(seat)))
        self.frames = {seat: frames for seat, (_, frames) in drivers.items()}
        """seat -> past steps its driver sees (0: raw observations, scripted players)."""
        self.actors = actors if actors is not None else _actors(env, 1, max([1, *self.frames.values()]))
        for seat, (driver, frames) in drivers.items():
            self.actors.bind(seat, driver, frames, not stochastic, [slot])
        self.actors.start([slot], {seat: obs[None] for seat, obs in self.obs.items()})
        self.returns = dict.fromkeys(env.possible_agents, 0.0)
        self.steps = 0
        self.infos: dict = {}

    @property
    def drivers(self) -> dict[str, Any]:
        """seat -> what drives it (a recurrent policy as its :class:`~selfplay.policies.RecurrentActor`)."""
        return {seat: self.actors.bindings[self.slot, seat].driver for seat in self.frames}

    @property
    def skills(self) -> dict[str, int]:
        """seat -> the skill its skill policy acted with on the last step (-1 before the first), for the seats a
        :class:`~selfplay.skills.SkillPolicy` drives."""
        return {
            seat: driver.skills_of([(self.slot, seat)])[0]
            for seat, driver in self.drivers.items()
            if isinstance(driver, SkillActor)
        }

    @property
    def cells(self) -> list[Cell]:
        """The game's live seats as cells of its :class:`~selfplay.acting.Actors`."""
        return [(self.slot, seat) for seat in self.env.agents]

    def view(self, seat: str) -> np.ndarray:
        """``seat``'s observation as its driver sees it: raw, its last frames channel-first, or a LOSI window.

        :param seat: one of the env's ``possible_agents``
        """
        return self.actors.view(seat, self.frames[seat], [self.slot])[0]

    def act(self) -> dict[str, Any]:
        """Every live seat's action for this one game (see :func:`batch_actions` for many games)."""
        return {seat: a for (_, seat), a in self.actors.act(self.cells).items()}

    def step(self, actions: dict) -> dict[str, float]:
        """Step the game; returns the step's rewards.

        :param actions: seat -> action for every live seat (what :meth:`act` gives)
        """
        self.obs, rewards, _, _, self.infos = self.env.step(actions)
        self.steps += 1
        for seat, r in rewards.items():
            self.returns[seat] += r
        self.actors.push(
            [self.slot],
            {seat: obs[None] for seat, obs in self.obs.items()},
            {seat: [actions[seat]] for seat in self.obs},
            {seat: np.array([rewards.get(seat, 0.0)], dtype=np.float32) for seat in self.obs},
        )
        return rewards

    def record(self) -> MatchRecord:
        """The game's record: who played where, returns, and the result (the game's places and its own fields)."""
        spec, players = self.spec, self.spec.players
        first_seats = [seats[0] for seats in self.seats]
        returns = [self.returns[s] for s in first_seats]
        result = self.entry.result(self.env, returns, [self.infos.get(s, {}) for s in first_seats])
        goals = None
        if self.entry.goals:  # the game's task done at the end, per player: any of its seats (lander: landed)
            reached = self.entry.state(self.env, self.infos)[next(iter(self.entry.goals))]
            agents = list(self.env.possible_agents)
            goals = [bool(any(reached[agents.index(s)] for s in seats)) for seats in self.seats]
        pair = len(players) == 2  # two-player games name each player's run, step and side too
        return MatchRecord(
            game=spec.key,
            seed=spec.seed,
            leg=spec.leg,
            steps=self.steps,
            seconds=round(time.perf_counter() - self.start, 3),
            players=[p.id for p in players],
            places=result.pop("places"),
            returns=returns,
            paradigms=[p.paradigm for p in players],
            result=result | (self.options or {}),
            goals=goals,
            runs=[p.run for p in players] if pair else [],
            checkpoint_steps=[p.step for p in players] if pair else [],
            sides=[self.entry.side(seat) for seat in first_seats] if pair else [],
        )


def batch_actions(games: list[Game | None], forward: Forward | None = None) -> list[dict]:
    """Actions of every live seat of ``games`` (one batch: their shared :class:`~selfplay.acting.Actors`): one
    forward pass per driver for all the seats it plays; without ``forward``, one stacked pass for the greedy
    MLP policies of one network shape.

    :param games: the batch's games, game i in slot i of their shared ``Actors``; None for an empty slot
    :param forward: ``forward(driver, obs, cells)`` computing a driver's batch of actions itself, or returning None
        to let the driver ``predict`` (:data:`~selfplay.acting.Forward`)
    :return: per entry of ``games``, seat -> action (``{}`` for an empty slot)
    """
    live = [g for g in games if g is not None]
    actions: list[dict] = [{} for _ in games]
    if not live:
        return actions
    chosen = live[0].actors.act([cell for g in live for cell in g.cells], forward, fuse=True)
    for (slot, seat), action in chosen.items():
        actions[slot][seat] = action
    return actions


StepHook = Callable[[int, Game, dict, dict, dict], None]
"""``on_step(slot, game, obs_before, actions, rewards)`` after every step of every game."""


def play_batched(
    specs: list[MatchSpec],
    entry: EnvEntry,
    env_options: dict[str, Any],
    cache: PolicyCache,
    on_result: Callable[[MatchRecord], None],
    stochastic: bool = False,
    batch: int = BATCH,
    forward: Forward | None = None,
    on_step: StepHook | None = None,
    on_end: Callable[[int, Game], None] | None = None,
) -> None:
    """Play ``specs`` ``batch`` games at a time; policies act once per step for all their seats.

    :param specs: the games to play, started in order
    :param entry: the game's registry entry
    :param env_options: constructor options of the games' envs: ``entry.make(**env_options)``
    :param cache: the checkpoint players' policies
    :param on_result: called with each game's record as the game ends (in order of finishing, not of ``specs``)
    :param stochastic: sample the policies' actions instead of taking the greedy ones
    :param batch: games stepped together, each in its own env
    :param forward: computes a driver's batch of actions itself, so that evaluations can read the policies'
        latents (``selfplay.commands.reports.evaluation``); None: the drivers predict (:func:`batch_actions`)
    :param on_step: ``on_step(slot, game, obs_before, actions, rewards)`` after every step of every game
        (:data:`StepHook`), e.g. to record every step
    :param on_end: ``on_end(slot, game)`` after a game's ``on_result``, before the next game takes its slot
    """
    queue = deque(specs)
    envs = [entry.make(**env_options) for _ in range(min(batch, len(specs)))]
    games: list[Game | None] = [None] * len(envs)
    actors = _actors(envs[0], len(envs), cache.depth(specs)) if envs else None

    def refill(i: int) -> None:
        games[i] = Game(queue.popleft(), envs[i], entry, cache, stochastic, i, actors) if queue else None

    for i in range(len(envs)):
        refill(i)
    try:
        with unchecked_distributions():  # the same numbers, less time per predict
            while any(g is not None for g in games):
                actions = batch_actions(games, forward)
                for i, g in enumerate(games):
                    if g is None:
                        continue
                    before = g.obs
                    rewards = g.step(actions[i])
                    if on_step is not None:
                        on_step(i, g, before, actions[i], rewards)
                    if not g.env.agents:
                        on_result(g.record())
                        if on_end is not None:
                            on_end(i, g)
                        refill(i)
    finally:
        for env in envs:
            env.close()


def play_naive(specs, entry, env_options, cache, on_result, stochastic: bool = False) -> None:
    """The baseline: one game at a time, one ``predict`` per seat per step (for the benchmark).

    :param specs: the games to play, in order
    :param entry: the game's registry entry
    :param env_options: constructor options of the one env every game is played in
    :param cache: the checkpoint players' policies
    :param on_result: called with each game's :class:`MatchRecord` as the game ends
    :param stochastic: sample the policies' actions instead of taking the greedy ones
    """
    env = entry.make(**env_options)
    for spec in specs:
        g = Game(spec, env, entry, cache, stochastic)
        while env.agents:
            actions = {}
            for cell in g.cells:
                actions.update({seat: a for (_, seat), a in g.actors.act([cell]).items()})
            g.step(actions)
        on_result(g.record())


_INHERITED: PolicyCache | None = None
"""The parent's loaded policies, which forked workers inherit instead of loading them again."""


def _worker(args) -> list[MatchRecord]:
    specs, env_name, env_options, records, stochastic, device = args
    torch.set_num_threads(1)
    cache = _INHERITED if _INHERITED is not None else PolicyCache(records, device)
    rows: list[MatchRecord] = []
    play_batched(specs, get_env(env_name), env_options, cache, rows.append, stochastic)
    return rows


class WorkerPool:
    """Worker processes that play games, at most ``BATCH`` a chunk; the caller writes the rows as each chunk comes
    back (one writer). Workers are forked where the OS can (Linux) when the pool opens, before any progress
    display starts a thread, so they start at once with the cache's policies loaded; elsewhere (or on a GPU) they
    start from :mod:`selfplay.processes` and load the policies from the checkpoints.

    :param cache: the policies: forked workers inherit those loaded, fresh ones load them again from its records
        on its device
    :param workers: worker processes (at least 1)
    """

    def __init__(self, cache: PolicyCache, workers: int):
        global _INHERITED
        self.cache, self.workers = cache, workers
        forking = "fork" in mp.get_all_start_methods() and cache.device == "cpu"  # never fork a CUDA context
        _INHERITED = cache if forking else None
        try:
            self.pool = (mp.get_context("fork") if forking else worker_context()).Pool(workers)
        finally:
            _INHERITED = None

    def play(self, specs, entry, env_options, on_result, stochastic: bool = False) -> None:
        """Play ``specs`` in the pool's workers; ``on_result`` gets every game's record in this process (one writer).

        :param specs: the games to play, cut into chunks of at most ``BATCH`` games
        :param entry: the game's registry entry (workers look it up again by its name)
        :param env_options: constructor options of the games' envs
        :param on_result: called with each game's :class:`MatchRecord`, a chunk's records together as the chunk
            returns (chunks in order of finishing)
        :param stochastic: sample the policies' actions instead of taking the greedy ones
        """
        args = _chunks(specs, self.workers, entry, env_options, self.cache, stochastic)
        for rows in self.pool.imap_unordered(_worker, args):
            for row in rows:
                on_result(row)

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc) -> None:
        self.pool.close()
        self.pool.join()


def _chunks(specs, workers: int, entry, env_options, cache: PolicyCache, stochastic: bool) -> list[tuple]:
    """``_worker``'s arguments for ``specs`` in chunks: a share each of ``workers`` when few games, else
    ``BATCH`` games a chunk."""
    size = min(BATCH, -(-len(specs) // workers))
    return [
        (specs[i : i + size], entry.name, env_options, cache.records, stochastic, cache.device)
        for i in range(0, len(specs), size)
    ]


class RayPool:
    """Chunks of games as Ray tasks (:mod:`selfplay.cluster`), each loading its policies from the checkpoints (a
    run root every node sees). The caller writes a chunk's rows when the chunk returns (one writer), so a chunk
    that Ray plays again after its worker died is written once.

    :param cache: the policies; the tasks load them again from its records on its device
    :param address: the Ray cluster's address; None: the cluster ``ray start`` runs on this machine, else a new
        local one for the pool's ``with`` block (:func:`selfplay.cluster.connected`)
    """

    def __init__(self, cache: PolicyCache, address: str | None = None):
        self.cache = cache
        self._connection = connected(address)

    def play(self, specs, entry, env_options, on_result, stochastic: bool = False) -> None:
        """Play ``specs`` as Ray tasks; ``on_result`` gets every game's record in this process, a chunk's once.

        :param specs: the games to play, cut into one chunk per cluster CPU (at most ``BATCH`` games each)
        :param entry: the game's registry entry (tasks look it up again by its name)
        :param env_options: constructor options of the games' envs
        :param on_result: called with each game's :class:`MatchRecord`, chunks in order of finishing
        :param stochastic: sample the policies' actions instead of taking the greedy ones
        """
        cpus = max(1, int(self.ray.cluster_resources().get("CPU", 1)))
        with RayExecutor(self.ray, self.cache.device) as tasks:
            chunks = _chunks(specs, cpus, entry, env_options, self.cache, stochastic)
            futures = [tasks.submit(_worker, args) for args in chunks]
            for future in as_completed(futures):
                for row in task_result(future):
                    on_result(row)

    def __enter__(self) -> RayPool:
        self.ray = self._connection.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self._connection.__exit__(*exc)


def play_in_workers(specs, entry, env_options, cache: PolicyCache, on_result, stochastic: bool, workers: int) -> None:
    """:meth:`WorkerPool.play` in a pool of ``workers`` opened for these games.

    :param specs: the games to play
    :param entry: the game's registry entry
    :param env_options: constructor options of the games' envs
    :param cache: the policies (see :class:`WorkerPool`)
    :param on_result: called in this process with each game's :class:`MatchRecord`
    :param stochastic: sample the policies' actions instead of taking the greedy ones
    :param workers: worker processes of the pool (at least 1)
    """
    with WorkerPool(cache, workers) as pool:
        pool.play(specs, entry, env_options, on_result, stochastic)


def tournament_id(env_id: str, stochastic: bool, seeds: int, base_seed: int, size: int = 2) -> str:
    """The id of a tournament's match table: what makes two tournaments' games comparable (env, greedy or sampled, seeds
    per pairing, base seed, players per game).

    :param env_id: the game's versioned id, e.g. ``multilander_v0``
    :param stochastic: whether actions are sampled rather than greedy
    :param seeds: seeds per pairing
    :param base_seed: the seed the game seeds are drawn from
    :param size: players per game
    :return: 10 hex digits (of a SHA-1), in the table's name ``matches_<id>.jsonl``
    """
    text = f"{env_id}|{'stochastic' if stochastic else 'deterministic'}|{seeds}|{base_seed}|{size}"
    return hashlib.sha1(text.encode()).hexdigest()[:10]
