"""Inference evaluations (seed 004): deterministic head-to-head episodes at every checkpoint.

Each judged side of a compared run is one *contender* (a lander team or a
racing car policy). At every checkpoint index ("inference session" i: the
i-th checkpoint of each run) contenders of different groups play each other
and every contender plays a fixed scripted opponent; at the last session
every contender also meets the other scripted anchors (:func:`plan_games`).
The result is the *records* table, one row per step per agent:

========================  ===================================================
column                    meaning
========================  ===================================================
episode                   evaluation game id (unique over the whole table)
session, checkpoint_step  checkpoint index, and that contender's env steps
contender, paradigm       run label (folder name) and its training paradigm
group                     what comparisons group by: the paradigm (seeds
                          pooled), or the run label when every run has the
                          same paradigm
opponent, opponent_group  who it played (a contender's label or a scripted
                          anchor) and that player's group
seed, leg, t              the game's seed, which side order (0, 1), the step
seat, role, side          e.g. ``blue_attacker``, ``attacker``, ``blue``
action / action_0..       the action taken (racing: in the env's symmetric
                          layout, ``multiracing.controls`` gives steer,
                          gas, brake)
reward                    the agent's reward for this step (lander: net)
obs_0..obs_{D-1}          the agent's observation (vector observations only)
z_0..z_{H-1}              the actor's last hidden layer (``latents=True``)
skill                     the skill in force (games with a SkillPolicy
                          seat only; -1 for the other seats)
lander: x, y, vx, vy,     the agent's own block of its side-canonical
angle, omega, left, right observation (normalised like LunarLander)
state columns             the game's ``EnvEntry.state`` after the step
                          (lander: out_of_bounds, crashed; racing: x_m, y_m,
                          vx_m, vy_m, speed, heading, tiles, finished)
========================  ===================================================

Save and reload it with :func:`save_records` / :func:`load_records` (parquet).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from gymnasium import spaces

from envs.registry import EnvEntry
from selfplay.atomic import write_atomic
from selfplay.commands.reports.network import PolicyNetwork
from selfplay.run import Player
from tournaments.matches import Game, MatchSpec, PolicyCache, game_seed, play_batched

DEFAULT_EPISODES = 20  # per pairing and checkpoint: ~1 min on 2 cores for two lander runs (seed 004: 2,000)
BATCH = 16  # games stepped together
MAX_OBS_COLUMNS = 128  # vector observations up to this size are recorded; pixels never are


@dataclass(frozen=True)
class Contender:
    """One compared run: the side it is judged by, at each of its checkpoints."""

    label: str
    paradigm: str
    group: str
    players: tuple[Player, ...]
    """The side's player at every checkpoint, oldest first."""


@dataclass(frozen=True)
class EvalGame:
    """One evaluation game: its match, the checkpoint index (session), its id, and the two players' labels and
    groups."""

    spec: MatchSpec
    session: int
    episode: int
    labels: tuple[str, str]
    groups: tuple[str, str]


def plan_games(
    contenders: list[Contender],
    sessions: int,
    episodes: int,
    base_seed: int = 0,
    opponent: Player | None = None,
    anchors: tuple[Player, ...] = (),
) -> list[EvalGame]:
    """The evaluation games, ``episodes`` per pairing (seeds shared, sides swapped every other game):

    * every session: every pair of contenders from different groups (head-to-head), and every
      contender against ``opponent`` (the fixed yardstick of the trend over checkpoints);
    * the last session: every contender against each of ``anchors`` (other than ``opponent``).

    :param contenders: the judged sides; pairs from different groups play each other head to head
    :param sessions: checkpoint indices to play, 0 .. ``sessions - 1``; every contender needs at least that many
        players (checkpoints)
    :param episodes: games per pairing and session: game ``e`` plays seed ``e // 2`` with side order ``e % 2``, so
        an even number plays every seed from both sides
    :param base_seed: the seeds are drawn from it with :func:`~tournaments.matches.game_seed`, the same for every
        pairing
    :param opponent: the scripted yardstick every contender plays at every session; None: none (then at least two
        contenders are needed, else ValueError)
    :param anchors: scripted players every contender meets at the last session only
    :return: the games in play order, their ``episode`` ids 0, 1, ...
    """
    if len(contenders) == 1 and opponent is None:
        raise ValueError("one contender needs an opponent")
    heads = [(a, b) for a, b in itertools.combinations(contenders, 2) if a.group != b.group]
    games: list[EvalGame] = []

    def add(session: int, a: Contender, b: Contender | Player) -> None:
        pb = b.players[session] if isinstance(b, Contender) else b
        name = b.label if isinstance(b, Contender) else b.id
        group = b.group if isinstance(b, Contender) else b.id
        for e in range(episodes):
            spec = MatchSpec((a.players[session], pb), game_seed(base_seed, e // 2), e % 2)
            games.append(EvalGame(spec, session, len(games), (a.label, name), (a.group, group)))

    for session in range(sessions):
        for a, b in heads:
            add(session, a, b)
        if opponent is not None:
            for a in contenders:
                add(session, a, opponent)
    for anchor in (x for x in anchors if opponent is None or x.id != opponent.id):
        for a in contenders:
            add(sessions - 1, a, anchor)
    return games


class _Recorder:
    """Everything one game produces, step by step, as arrays (turned into rows when it ends)."""

    def __init__(self, game: EvalGame, seats: list[str], keep_obs: bool):
        self.game, self.seats, self.keep_obs = game, seats, keep_obs
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.rewards: list[np.ndarray] = []
        self.latents: dict[str, list[np.ndarray]] = {s: [] for s in seats}
        self.skills: list[np.ndarray] = []
        self.extras: list[dict[str, np.ndarray]] = []

    @classmethod
    def start(cls, game: EvalGame, env) -> _Recorder:
        """A recorder for ``game`` played in ``env``: it keeps the observations unless they are pixels or too long."""
        space = env.observation_space(env.possible_agents[0])
        keep = space.dtype != np.uint8 and int(np.prod(space.shape)) <= MAX_OBS_COLUMNS
        return cls(game, list(env.possible_agents), keep)

    def step(self, before: dict, actions: dict, rewards: dict, skills: np.ndarray | None = None) -> None:
        """Every seat's observation (if kept), action and reward of one step, and the skills in force (games with a
        skill policy)."""
        if skills is not None:
            self.skills.append(skills)
        if self.keep_obs:
            self.obs.append(np.stack([before[s] for s in self.seats]))
        self.actions.append(np.stack([np.atleast_1d(np.asarray(actions[s], dtype=np.float32)) for s in self.seats]))
        self.rewards.append(np.array([rewards.get(s, 0.0) for s in self.seats], dtype=np.float32))


def evaluate(
    games: list[EvalGame],
    entry: EnvEntry,
    env_options: dict[str, Any],
    cache: PolicyCache,
    latents: Callable[[EvalGame], bool] = lambda g: False,
    on_game: Callable[[], None] = lambda: None,
) -> pd.DataFrame:
    """Play ``games`` greedily, ``BATCH`` at a time, and return the records table (see the module doc).

    The tournament's batched engine plays them (same seating, frame stacks and
    LSTM states); feed-forward policies act through :class:`PolicyNetwork`
    so their latents can be kept, recurrent ones through their own ``predict``.

    :param games: from :func:`plan_games`
    :param entry: the game's registry entry (its roles, sides, state columns and observation layout)
    :param env_options: keyword arguments of the game's ``make``
    :param cache: loads the checkpoint policies, once each, on its device
    :param latents: whether to record a game's ``z_*`` columns (the actor's last hidden layer; feed-forward
        policies only); default: no game
    :param on_game: called with no arguments after each game ends, e.g. to advance a progress bar
    """
    networks: dict[int, tuple[Any, PolicyNetwork | None]] = {}  # id -> (driver, its network); ids can be reused
    by_spec = {id(g.spec): g for g in games}
    recorders: dict[int, _Recorder] = {}
    pending: dict[tuple[int, str], np.ndarray] = {}  # (slot, seat) -> latent of the step being played
    chunks: list[pd.DataFrame] = []

    def forward(driver, obs: np.ndarray, members: list[tuple[int, str]]) -> np.ndarray | None:
        known = networks.get(id(driver))
        if known is None or known[0] is not driver:
            known = networks[id(driver)] = (driver, PolicyNetwork(driver) if PolicyNetwork.supports(driver) else None)
        net = known[1]
        if net is None:
            return None
        actions, z = net.act(obs)
        pending.update(zip(members, z))
        return actions

    def on_step(slot: int, play: Game, before: dict, actions: dict, rewards: dict) -> None:
        rec = recorders.get(slot)
        if rec is None:
            rec = recorders[slot] = _Recorder.start(by_spec[id(play.spec)], play.env)
        rec.step(before, actions, rewards, skills_in_force(play, rec.seats))
        for seat in rec.seats:
            z = pending.pop((slot, seat), None)
            if z is not None and latents(rec.game):
                rec.latents[seat].append(z)
        rec.extras.append(entry.state(play.env, play.infos))

    def on_end(slot: int, play: Game) -> None:
        chunks.append(_rows(recorders.pop(slot), play, entry, play.record().places))
        on_game()

    play_batched(
        [g.spec for g in games],
        entry,
        env_options,
        cache,
        on_result=lambda row: None,
        batch=BATCH,
        forward=forward,
        on_step=on_step,
        on_end=on_end,
    )
    return pd.concat(chunks, ignore_index=True) if chunks else pd.DataFrame()


def skills_in_force(play: Game, seats: list[str]) -> np.ndarray | None:
    """The skill each seat's driver acted with on the step just played (-1 for a seat without skills); None where
    no seat of the game is driven by a :class:`~selfplay.skills.SkillPolicy`.

    :param play: a game in progress of the batched engine
    :param seats: its seats, in the order of the result
    """
    found = play.skills
    return np.array([found.get(seat, -1) for seat in seats]) if found else None


def _rows(rec: _Recorder, play: Game, entry: EnvEntry, places: list[int]) -> pd.DataFrame:
    game = rec.game
    obs = np.stack(rec.obs) if rec.keep_obs else None  # (T, S, D)
    acts = np.stack(rec.actions)  # (T, S, A)
    rewards = np.stack(rec.rewards)  # (T, S)
    steps, n_seats = rewards.shape
    owner = {seat: p for p, seats in enumerate(play.seats) for seat in seats}  # seat -> the player driving it
    frames = []
    for s, seat in enumerate(rec.seats):
        p = owner[seat]
        cols: dict[str, Any] = {
            "episode": game.episode,
            "session": game.session,
            "checkpoint_step": game.spec.players[p].step,
            "contender": game.labels[p],
            "paradigm": game.spec.players[p].paradigm,
            "group": game.groups[p],
            "opponent": game.labels[1 - p],
            "opponent_group": game.groups[1 - p],
            "seed": game.spec.seed,
            "leg": game.spec.leg,
            "t": np.arange(steps),
            "seat": seat,
            "role": entry.role(seat),
            "side": entry.side(seat),
            "reward": rewards[:, s],
            "place": places[p],
        }
        a = acts[:, s]
        if a.shape[1] == 1:
            discrete = isinstance(play.env.action_space(seat), spaces.Discrete)
            cols["action"] = a[:, 0].astype(np.int64) if discrete else a[:, 0]
        else:
            cols |= {f"action_{k}": a[:, k] for k in range(a.shape[1])}
        if obs is not None:
            o = obs[:, s]
            cols |= {f"obs_{k}": o[:, k].astype(np.float32) for k in range(o.shape[1])}
        layout, own = entry.obs_layout, f"own_{entry.role(seat)}"
        if obs is not None and layout is not None and own in layout.blocks:  # the agent's own block, e.g. x, y, angle
            cols |= {name: o[:, layout.offset(own, name)].astype(np.float32) for name in layout.fields}
        cols |= {k: np.array([e[k][s] for e in rec.extras]) for k in rec.extras[0]}
        if rec.skills:
            cols["skill"] = np.stack(rec.skills)[:, s]
        if latents := rec.latents[seat]:
            z = np.stack(latents)
            cols |= {f"z_{k}": z[:, k] for k in range(z.shape[1])}
        frames.append(pd.DataFrame(cols))
    return pd.concat(frames, ignore_index=True)


def episodes_table(records: pd.DataFrame, goal: str | None = None) -> pd.DataFrame:
    """One row per (episode, contender): session, group, steps, the episode return, its place and score.

    ``place`` is the game's own result (``EnvEntry.result``, the tournament's rule: 1 = best, shared
    in a draw); ``score`` is 1 for the best place, split when shared, else 0. Lander returns are net
    (zero-sum): one agent's return is its team's net reward. Games with a ``finished`` state column
    (racing) add ``finished`` and ``finish_t`` (steps to complete the lap, NaN if it did not). With ``goal``
    (the game's first ``EnvEntry.goals`` column), ``goal`` says whether any of the contender's seats had done
    the task at the episode's last step (the lander: its descender resting on the pad), and ``opponent_goal``
    the same of the other side in that episode.

    :param records: the records table of :func:`evaluate`
    :param goal: a boolean state column of ``records``, the game's first ``EnvEntry.goals`` key; None (or a column
        ``records`` lacks): no ``goal`` / ``opponent_goal`` columns
    """
    first_seat = records.groupby(["episode", "contender"])["seat"].transform("min")
    own = records[records["seat"] == first_seat]
    keys = [
        "episode",
        "contender",
        "session",
        "checkpoint_step",
        "paradigm",
        "group",
        "opponent",
        "opponent_group",
        "seed",
        "leg",
        "side",
    ]
    keys = [k for k in keys if k in records]
    table = (
        own.groupby(keys, sort=True)
        .agg(steps=("t", "size"), net_return=("reward", "sum"), place=("place", "first"))
        .reset_index()
    )
    if "finished" in records:
        done = own[own["finished"]].groupby(["episode", "contender"])["t"].min().rename("finish_t")
        table = table.join(done, on=["episode", "contender"])
        table["finished"] = table["finish_t"].notna()
    if goal is not None and goal in records:
        last = records[records["t"] == records.groupby("episode")["t"].transform("max")]
        reached = last.groupby(["episode", "contender"])[goal].any().rename("goal").astype(float)
        table = table.join(reached, on=["episode", "contender"])
        total = table.groupby("episode")["goal"].transform("sum")
        table["opponent_goal"] = total - table["goal"]  # two sides per episode
    best = table.groupby("episode")["place"].transform("min")
    shared = table.groupby(["episode", "place"])["place"].transform("size")
    table["score"] = np.where(table["place"] == best, 1.0 / shared, 0.0)
    return table


def save_records(records: pd.DataFrame, path: str | Path) -> Path:
    """Write the records table as parquet, atomically.

    :param records: the records table of :func:`evaluate`
    :param path: the parquet file to write (replaced if it exists)
    :return: the written file's path
    """
    return write_atomic(path, lambda tmp: records.to_parquet(tmp, index=False))


def load_records(path: str | Path) -> pd.DataFrame:
    """The records table :func:`save_records` wrote.

    :param path: the parquet file
    """
    return pd.read_parquet(path)
