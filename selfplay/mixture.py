"""Mixtures of opponent strategies: one member drawn per episode, its identity hidden from the learner.

A mixture (``TrainConfig.pool = "mixture"``, members in ``pool_mixture``) is
a named set of opponents for fot and selfplay. A member is

- ``default``: the paradigm's own opponent (fot: the frozen side; selfplay:
  the learner's latest snapshot);
- a scripted player of the game (``EnvEntry.scripted``: a lander team
  strategy, a racing style, random, noop);
- a checkpoint ``RUN[@STEP][:SIDE]`` (its last checkpoint and first learning
  side by default), loaded without unpickling (:mod:`selfplay.checkpoints`).

Each game copy draws its member when its episode starts, from a generator
seeded by (run seed, env step, copy), so a resumed run draws the same way.
The member drives every opponent seat of that copy (a lander team's two
roles alike). The observations carry nothing of the draw; the learner's
score against each member is logged (``mixture/win_rate/ID``, its player id)
and kept in every checkpoint's ``state.json``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from selfplay.errors import UsageError
from selfplay.players import resolve_player
from selfplay.run import Player

DEFAULT = "default"
DRAW_STREAM = 0x4D49  # keeps the mixture's draws apart from the engine's other seeded streams


def parse_members(names: tuple[str, ...], entry, env) -> tuple[Player, ...]:
    """The players ``names`` stand for (``default`` as a player of that id), each checked against the game
    ``entry`` for every seat, since a member may meet the learner on either side.

    :param names: ``pool_mixture``'s members: ``default``, scripted players of the game or checkpoints
        ``RUN[@STEP][:SIDE]``
    :param entry: the game's :class:`~envs.registry.EnvEntry`
    :param env: a probe of the game, built with the run's ``env_options``, whose seats the members are checked on
    """
    members = []
    for name in names:
        if name == DEFAULT:
            members.append(Player(DEFAULT, paradigm=""))
        else:
            members.append(resolve_player(entry, env, name, what="mixture member", also=(DEFAULT,))[0])
    return tuple(members)


@dataclass
class MemberScore:
    """The learner's score against one mixture member."""

    wins: float = 0.0
    """The learner's score against the member (1 win, 0.5 draw), summed over episodes."""
    games: int = 0


class Mixture:
    """Which member each of ``n_envs`` game copies plays now, and the learner's score against each member.

    :param members: the mixture's players (:func:`parse_members`); none is a UsageError
    :param n_envs: game copies, each drawing its own member
    :param seed: the run's seed, which with the env step and the copy seeds every draw
    :param weights: each member's weight, in ``members``' order, scaled to sum to 1 (empty: uniform draws)
    """

    def __init__(self, members: tuple[Player, ...], n_envs: int, seed: int, weights: tuple[float, ...] = ()):
        if not members:
            raise UsageError("a mixture needs at least one member")
        self.members = members
        self.probabilities = np.asarray(weights, dtype=float) / sum(weights) if weights else None
        """Each member's chance of being drawn (None: uniform)."""
        self.seed = seed
        self.drawn = np.zeros(n_envs, dtype=np.int64)
        """copy -> index of the member it plays in its current episode."""
        self.scores = {m.id: MemberScore() for m in members}
        """member (its player id) -> the learner's score against it so far."""
        self._recent: dict[str, list[float]] = {m.id: [] for m in members}

    def draw(self, copies, env_steps: int) -> None:
        """New episodes in ``copies``: each draws its member (uniformly, or by :attr:`probabilities`) from (seed,
        ``env_steps``, copy).

        :param copies: indices of the copies whose episodes start
        :param env_steps: the run's env steps now (``EngineState.env_steps``), so a resumed run draws as an
            uninterrupted one does
        """
        for k in copies:
            rng = np.random.default_rng([self.seed, env_steps, int(k), DRAW_STREAM])
            if self.probabilities is None:
                self.drawn[k] = int(rng.integers(len(self.members)))
            else:
                self.drawn[k] = int(rng.choice(len(self.members), p=self.probabilities))

    def member_of(self, copy: int) -> Player:
        """The member copy ``copy`` plays in its current episode.

        :param copy: a game copy's index
        """
        return self.members[int(self.drawn[copy])]

    def record(self, copy: int, score: float) -> None:
        """The learner scored ``score`` in the episode copy ``copy`` just finished.

        :param copy: the copy whose episode ended, before it draws its next member
        :param score: the learner's score against the member: 1 win, 0.5 draw, 0 loss
        """
        name = self.member_of(copy).id
        self.scores[name].wins += score
        self.scores[name].games += 1
        self._recent[name].append(score)

    def recent_win_rates(self) -> dict[str, float]:
        """Per member, the mean score over the episodes recorded since the last call (then cleared)."""
        rates = {name: float(np.mean(scores)) for name, scores in self._recent.items() if scores}
        for scores in self._recent.values():
            scores.clear()
        return rates

    def state(self) -> dict[str, Any]:
        """The scores, for a checkpoint's state.json (:meth:`restore` puts them back)."""
        return {name: {"wins": s.wins, "games": s.games} for name, s in self.scores.items()}

    def restore(self, state: dict[str, Any]) -> None:
        """Put back the scores :meth:`state` saved (members no longer in the mixture ignored).

        :param state: member id -> ``{"wins": ..., "games": ...}``, as :meth:`state` returned it (a checkpoint's
            state.json)
        """
        for name, s in state.items():
            if name in self.scores:
                self.scores[name] = MemberScore(float(s["wins"]), int(s["games"]))
