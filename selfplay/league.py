"""League training (AlphaStar, Vinyals et al. 2019): main agents, main exploiters and league exploiters.

The ``league`` paradigm (:func:`selfplay.paradigms.build_paradigm`) gives every league player one policy per role
(``PLAYER_ROLE``, e.g. ``main_agent_0_descender``) and a turn of one rollout on each side; this module decides,
at each turn, who the player meets, and keeps the league between turns:

- **matchmaking** (:meth:`League.choose`), AlphaStar's published rules: a main agent plays prioritised fictitious
  self-play (PFSP) against every frozen member half of the time, 15% of the time checks the exploiters'
  snapshots and the past snapshots of a main agent (itself, with one) it may have forgotten, and otherwise plays
  self-play (against a main agent, or its snapshots when that one wins too often); a main exploiter plays the
  current main agents (their snapshots while it cannot win); a league exploiter plays PFSP against every frozen
  member. PFSP weights a candidate by the player's win rate ``x`` against it: ``(1-x)^2`` "hard", ``x(1-x)``
  "variance", ``min(0.5, 1-x)`` for league exploiters (:func:`pfsp`);
- **the payoff table** (:class:`PayoffTable`): the league's own games, each scored 1 / 0.5 / 0 from the player's
  side, old games decaying;
- **freezing** (:meth:`League.ready_to_freeze`, :meth:`League.freeze`): after ``min_steps`` of its own env steps
  a player is frozen into the league once it beats every frozen member (a main exploiter: every main agent)
  with a win rate above ``threshold``, and after ``max_steps`` whatever its record; a frozen main exploiter goes
  back to its starting weights, a league exploiter with probability ``reset_probability``.

Every main agent's starting weights are a frozen member from the start, as in AlphaStar, so no draw is ever
empty. Frozen members are folders of plain SB3 zips, ``RUN/league/PLAYER@ENV_STEP/POLICY.zip``, written once:
players of their own (``selfplay play``, ``exploit``, a mixture member: ``RUN/league/PLAYER@ENV_STEP``,
:func:`selfplay.run.member_player`); the starting weights (and optimizer states) of every player are
``RUN/league/start/PLAYER.pt``. The rest of the league travels in every checkpoint's ``state.json``
(``"league"``), so a killed run resumes with the same payoff table, members and turns.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm

from selfplay.atomic import write_tensors
from selfplay.checkpoints import zip_weights
from selfplay.config import TrainConfig
from selfplay.policies import save_model

KINDS = ("main_agent", "main_exploiter", "league_exploiter")
"""The league's roles (AlphaStar's), in the order the league's players are listed."""
PFSP_WEIGHTINGS = {
    "hard": lambda x: (1.0 - x) ** 2,
    "variance": lambda x: x * (1.0 - x),
    "linear_capped": lambda x: np.minimum(0.5, 1.0 - x),
}
"""AlphaStar's PFSP weightings of a candidate, from the player's win rate ``x`` against it."""
PFSP_SHARE = 0.5  # main agents: the share of turns against every frozen member
VERIFY_SHARE = 0.15  # main agents: the share of turns that look for exploiters and forgotten snapshots
SELFPLAY_FLOOR = 0.3  # main agents play a main agent itself while they win above this, else its snapshots
FORGOTTEN = 0.7  # ...and revisit an own past snapshot they win below this against
EXPLOITER_FLOOR = 0.1  # main exploiters play the main agent itself while they win above this


def pfsp(win_rates: Sequence[float], weighting: str) -> np.ndarray:
    """Prioritised fictitious self-play: the probability of meeting each candidate, from the player's win rates.

    :param win_rates: the player's win rate against each candidate, in [0, 1]
    :param weighting: a key of :data:`PFSP_WEIGHTINGS` (``hard``, ``variance``, ``linear_capped``)
    :return: probabilities in the candidates' order, uniform where every weight is 0 (say ``variance`` when
        every rate is 0 or 1)
    """
    weights = PFSP_WEIGHTINGS[weighting](np.asarray(win_rates, dtype=float))
    total = weights.sum()
    return weights / total if total > 1e-10 else np.full(len(weights), 1.0 / len(weights))


def before_monotonic_tail(win_rates: list[float]) -> int:
    """How many of a player's own past snapshots (oldest first) are worth revisiting: those up to the last one the
    player beats more often than the one before it. Win rates that only fall from some snapshot on mean the
    newer snapshots are simply stronger, not forgotten (AlphaStar's check of forgetting skips them).

    :param win_rates: the player's win rates against its snapshots, oldest first
    :return: a length of the list's prefix; 0 when the rates never rise
    """
    for i in range(len(win_rates) - 1, 0, -1):
        if win_rates[i - 1] < win_rates[i]:
            return i + 1
    return 0


@dataclass
class PayoffTable:
    """The league's games: each ordered pair's decayed score and game count (``home`` scored against ``away``)."""

    decay: float = 0.99
    """Each new game between a pair first multiplies that pair's past games by this."""
    wins: dict[str, dict[str, float]] = field(default_factory=dict)
    games: dict[str, dict[str, float]] = field(default_factory=dict)

    def record(self, home: str, away: str, score: float) -> None:
        """``home`` scored ``score`` (1 win, 0.5 draw, 0 loss) in a game against ``away``; both sides are kept.

        :param home: the player whose score it is
        :param away: its opponent, credited ``1 - score``
        :param score: in [0, 1]
        """
        for a, b, s in ((home, away, score), (away, home, 1.0 - score)):
            w, g = self.wins.setdefault(a, {}), self.games.setdefault(a, {})
            w[b] = w.get(b, 0.0) * self.decay + s
            g[b] = g.get(b, 0.0) * self.decay + 1.0

    def win_rate(self, home: str, away: str) -> float:
        """``home``'s decayed mean score against ``away``; 0.5 before any game between them.

        :param home: a player or member id
        :param away: another one
        """
        games = self.games.get(home, {}).get(away, 0.0)
        return self.wins[home][away] / games if games > 0 else 0.5

    def win_rates(self, home: str, aways: Sequence[str]) -> list[float]:
        """:meth:`win_rate` of ``home`` against each of ``aways``, in order.

        :param home: a player or member id
        :param aways: the opponents
        """
        return [self.win_rate(home, away) for away in aways]


@dataclass
class Member:
    """A frozen copy of a league player: its policies' SB3 zips in ``RUN/league/ID/``."""

    id: str
    """``PLAYER@ENV_STEP``."""
    player: str
    """The league player it was frozen from."""
    env_step: int


@dataclass
class LeaguePlayer:
    """One learning player of the league and its progress since it was last frozen."""

    name: str
    """``KIND_INDEX``, e.g. ``main_exploiter_0``."""
    kind: str
    """One of :data:`KINDS`."""
    steps: int = 0
    """Env steps played on its turns since it was last frozen (or started)."""


def league_players(cfg: TrainConfig) -> list[LeaguePlayer]:
    """The league's learning players, ``KIND_INDEX``: as many of each kind as ``cfg`` says, in :data:`KINDS` order.

    :param cfg: a league run's config (``league_main_agents``, ``league_main_exploiters``, ``league_exploiters``)
    """
    counts = (cfg.league_main_agents, cfg.league_main_exploiters, cfg.league_exploiters)
    return [LeaguePlayer(f"{kind}_{i}", kind) for kind, n in zip(KINDS, counts) for i in range(n)]


def league_policy(player: str, role: str) -> str:
    """The name of ``player``'s policy for the game role ``role``.

    :param player: a league player's name, e.g. ``main_agent_0``
    :param role: a role of the game, e.g. ``descender``
    """
    return f"{player}_{role}"


@dataclass
class League:
    """The league of one run: its players, frozen members, payoff table and who each turn's player meets.

    :param folder: where members' and starting weights live (``RUN/league``)
    :param roles: the game roles every player has a policy for
    :param players: the learning players (:func:`league_players`)
    """

    folder: Path
    roles: tuple[str, ...]
    players: list[LeaguePlayer]
    threshold: float = 0.7
    min_steps: int = 20_000
    max_steps: int = 60_000
    reset_probability: float = 0.25
    payoff: PayoffTable = field(default_factory=PayoffTable)
    members: list[Member] = field(default_factory=list)
    opponent: str | None = None
    """Who the player of the current turn meets: a league player's name (its current weights) or a member id."""

    def player(self, name: str) -> LeaguePlayer:
        """The league player called ``name``.

        :param name: a player's name, e.g. ``main_agent_0``
        :raises KeyError: no player has that name
        """
        return next(p for p in self.players if p.name == name)

    def player_of(self, policy: str) -> str:
        """The league player whose policy ``policy`` is.

        :param policy: a policy name of the league paradigm, ``PLAYER_ROLE``
        :raises KeyError: it belongs to none
        """
        for p in self.players:
            if policy in (league_policy(p.name, role) for role in self.roles):
                return p.name
        raise KeyError(policy)

    def policies(self, player: str) -> dict[str, str]:
        """``player``'s policy of every role: role -> policy name.

        :param player: a league player's name
        """
        return {role: league_policy(player, role) for role in self.roles}

    # --- the start ------------------------------------------------------------------------------------------
    def start(self, models: Mapping[str, BaseAlgorithm]) -> None:
        """A new league: keep every player's starting weights and optimizer states (exploiters go back to them)
        and freeze every main agent's as the league's first members.

        :param models: policy name -> its SB3 model, as training starts (after any ``init``)
        """
        for p in self.players:
            saved = {
                role: {
                    "policy": models[name].policy.state_dict(),
                    "optimizer": models[name].policy.optimizer.state_dict(),
                }
                for role, name in self.policies(p.name).items()
            }
            write_tensors(self.folder / "start" / f"{p.name}.pt", saved)
            if p.kind == "main_agent":
                self._add_member(p.name, 0, models)

    def starting_weights(self, player: str) -> dict[str, dict[str, Any]]:
        """``player``'s starting weights and optimizer state by role (``{"policy": ..., "optimizer": ...}``).

        :param player: a league player's name
        """
        return torch.load(self.folder / "start" / f"{player}.pt", map_location="cpu", weights_only=True)

    # --- matchmaking ----------------------------------------------------------------------------------------
    def choose(self, player: str, rng: np.random.Generator) -> str:
        """Draw who ``player`` meets on its turn (AlphaStar's rules for its kind); it becomes :attr:`opponent`.

        :param player: the league player whose turn it is
        :param rng: the generator of the draw
        :return: a league player's name (that player's current weights; ``player`` itself: self-play) or the id
            of a frozen member
        """
        kind = self.player(player).kind
        if kind == "main_agent":
            chosen = self._main_agent_opponent(player, rng)
        elif kind == "main_exploiter":
            main = self._pick(rng, self._names("main_agent"))
            beaten = self.payoff.win_rate(player, main) > EXPLOITER_FLOOR
            chosen = main if beaten else self._pfsp(player, self._frozen_of([main]), "variance", rng)
        else:
            chosen = self._pfsp(player, self._frozen_of(self._names()), "linear_capped", rng)
        self.opponent = chosen
        return chosen

    def _main_agent_opponent(self, player: str, rng: np.random.Generator) -> str:
        coin = rng.random()
        if coin < PFSP_SHARE:
            return self._pfsp(player, [m.id for m in self.members], "hard", rng)
        main = self._pick(rng, self._names("main_agent"))
        if coin < PFSP_SHARE + VERIFY_SHARE:
            exploiters = self._frozen_of(self._names("main_exploiter"))
            rates = self.payoff.win_rates(player, exploiters)
            if exploiters and min(rates) < SELFPLAY_FLOOR:
                return self._pfsp(player, exploiters, "hard", rng)
            own = self._frozen_of([main])
            own = own[: before_monotonic_tail(self.payoff.win_rates(player, own))]
            if own and min(self.payoff.win_rates(player, own)) < FORGOTTEN:
                return self._pfsp(player, own, "hard", rng)
        if self.payoff.win_rate(player, main) > SELFPLAY_FLOOR:
            return main
        return self._pfsp(player, self._frozen_of([main]), "variance", rng)

    def _names(self, kind: str | None = None) -> list[str]:
        return [p.name for p in self.players if kind is None or p.kind == kind]

    def _frozen_of(self, players: list[str]) -> list[str]:
        return [m.id for m in self.members if m.player in players]

    @staticmethod
    def _pick(rng: np.random.Generator, names: list[str]) -> str:
        return names[int(rng.integers(len(names)))]

    def _pfsp(self, player: str, candidates: list[str], weighting: str, rng: np.random.Generator) -> str:
        assert candidates, "every main agent is a member from the start (League.start)"
        p = pfsp(self.payoff.win_rates(player, candidates), weighting)
        return candidates[int(rng.choice(len(candidates), p=p))]

    def opponent_weights(self, player: str, live: Mapping[str, torch.nn.Module]) -> dict[str, dict[str, Any]]:
        """The weights the current :attr:`opponent` plays with, under ``player``'s policy names (the names its
        turn's snapshot drivers carry); empty when the opponent is ``player`` itself (its latest weights).

        :param player: the league player whose turn it is
        :param live: policy name -> the live torch module of every league policy
        """
        if self.opponent is None or self.opponent == player:
            return {}
        if self.opponent in self._names():
            by_role = {role: live[name].state_dict() for role, name in self.policies(self.opponent).items()}
        else:
            member = self.member(self.opponent)
            by_role = {
                role: zip_weights(self.folder / member.id / f"{name}.zip")
                for role, name in self.policies(member.player).items()
            }
        return {league_policy(player, role): weights for role, weights in by_role.items()}

    # --- games and freezing ----------------------------------------------------------------------------------
    def record(self, player: str, score: float) -> None:
        """``player`` scored ``score`` (1 / 0.5 / 0) in a game of its turn against the current :attr:`opponent`.

        :param player: the league player whose turn it is
        :param score: its result; a game against itself says nothing and is not kept
        """
        if self.opponent is not None and self.opponent != player:
            self.payoff.record(player, self.opponent, score)

    def ready_to_freeze(self, player: str) -> bool:
        """Whether ``player`` is due to be frozen into the league (see the module's rules).

        :param player: a league player's name
        """
        p = self.player(player)
        if p.steps < self.min_steps:
            return False
        targets = self._names("main_agent") if p.kind == "main_exploiter" else [m.id for m in self.members]
        rates = self.payoff.win_rates(player, targets)
        return p.steps >= self.max_steps or (bool(rates) and min(rates) > self.threshold)

    def freeze(self, player: str, env_step: int, models: Mapping[str, BaseAlgorithm], rng: np.random.Generator) -> bool:
        """Freeze ``player``'s current weights as a new member and start counting its steps again.

        :param player: a league player's name
        :param env_step: the run's env steps now (the member's id is ``PLAYER@ENV_STEP``)
        :param models: policy name -> the SB3 model of every league policy (the member is a copy of ``player``'s)
        :param rng: draws whether a league exploiter goes back to its starting weights
        :return: whether ``player`` should go back to its starting weights now (the caller loads them)
        """
        p = self.player(player)
        self._add_member(player, env_step, models)
        p.steps = 0
        if p.kind == "main_exploiter":
            return True
        return p.kind == "league_exploiter" and bool(rng.random() < self.reset_probability)

    def _add_member(self, player: str, env_step: int, models: Mapping[str, BaseAlgorithm]) -> None:
        """Freeze ``player``'s policies as the member ``PLAYER@ENV_STEP``: a folder of plain SB3 zips, complete
        before it gets its name (a resumed run writes the same member again, the same weights)."""
        member = Member(f"{player}@{env_step}", player, env_step)
        tmp = self.folder / f".tmp-{member.id}"
        shutil.rmtree(tmp, ignore_errors=True)
        for name in self.policies(player).values():
            save_model(models[name], tmp / f"{name}.zip")
        shutil.rmtree(self.folder / member.id, ignore_errors=True)
        os.replace(tmp, self.folder / member.id)
        self.members.append(member)

    def member(self, member_id: str) -> Member:
        """The frozen member ``member_id``.

        :param member_id: ``PLAYER@ENV_STEP``
        :raises StopIteration: no such member
        """
        return next(m for m in self.members if m.id == member_id)

    # --- persistence -----------------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """The league's state for a checkpoint's state.json (:meth:`restore` puts it back)."""
        return {
            "players": [asdict(p) for p in self.players],
            "members": [asdict(m) for m in self.members],
            "payoff": {"wins": self.payoff.wins, "games": self.payoff.games},
            "opponent": self.opponent,
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Put back what :meth:`state` saved.

        :param state: :meth:`state`'s dict, through state.json
        """
        steps = {p["name"]: p["steps"] for p in state["players"]}
        for p in self.players:
            p.steps = steps[p.name]
        self.members = [Member(**m) for m in state["members"]]
        self.payoff.wins, self.payoff.games = state["payoff"]["wins"], state["payoff"]["games"]
        self.opponent = state["opponent"]
