"""Self-play opponent pools: the learning side's past snapshots, who to play next, and an online Elo.

Kinds (``TrainConfig.pool``; ``mixture``, opponent strategies drawn per episode, is :mod:`selfplay.mixture`):

- ``latest``: the learner's current weights, copied at each rollout (seed 002);
- ``history``: Unity ML-Agents' ghost trainer: a snapshot every ``save_steps``,
  the last ``window`` kept, a new opponent every ``swap_steps``, the latest one
  with probability ``play_against_latest_ratio`` and otherwise uniform;
- ``recent_fraction``: uniform over the most recent fraction of the history
  (Bansal et al. 2017);
- ``pfsp``: prioritised fictitious self-play (AlphaStar, Vinyals et al. 2019):
  opponents weighted by ``(1 - learner's win rate against them)^2``.

``current is None`` means the paradigm's default opponent: in ``selfplay`` the
learner's latest weights; in ``fot`` (``anchor=True``) the frozen team, which
then stays a candidate of every draw (``recent_fraction`` and ``pfsp`` too)
and keeps its own score and Elo.

Snapshots are weight files under ``RUN/pool/`` written once and never touched
again; the pool's bookkeeping travels in every checkpoint's ``state.json`` so
``--resume`` restores it with the learner.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from selfplay.atomic import write_tensors

SNAPSHOT_POOLS = ("history", "recent_fraction", "pfsp")
"""The kinds that keep snapshots of the learners."""
POOL_KINDS = ("latest", *SNAPSHOT_POOLS, "mixture")
"""``TrainConfig.pool``: ``mixture`` draws opponent strategies per episode instead (see selfplay.mixture)."""
POOL_PARADIGMS = ("selfplay", "fot")
ELO_K = 16.0  # online Elo step for learner-vs-snapshot results
PFSP_POWER = 2.0  # AlphaStar's f_hard(x) = (1 - x)^p


@dataclass
class Snapshot:
    """One saved snapshot of the learners, and the learner's record against it."""

    id: int
    env_step: int
    wins: float = 0.0
    """The learner's score against this snapshot, summed over games."""
    games: int = 0
    elo: float = 0.0

    def learner_win_rate(self) -> float:
        """The learner's mean score against the snapshot (0.5 before any game)."""
        return self.wins / self.games if self.games else 0.5


@dataclass
class OpponentPool:
    """Past snapshots of the learners that self-play (and fot with a pool) draw opponents from: when to save one, which
    to play, and the learner's Elo against them."""

    kind: str
    folder: Path
    save_steps: int
    swap_steps: int
    window: int
    latest_ratio: float
    recent_fraction: float
    anchor: bool = False
    """fot: the default opponent (``current is None``) is the frozen team, a permanent candidate."""
    snapshots: list[Snapshot] = field(default_factory=list)
    anchor_record: Snapshot = field(default_factory=lambda: Snapshot(-1, 0))
    """The learner's score and Elo against the frozen team (``anchor`` only)."""
    learner_elo: float = 0.0
    last_save: int = -(10**12)
    last_swap: int = -(10**12)
    current: int | None = None
    """Snapshot id the learner plays now (None: the default opponent, the latest weights; with ``anchor``, the frozen
    team)."""
    current_since: int = -(10**12)
    """Env step at which ``current`` was drawn in place of another: games started before it met two opponents."""

    # --- snapshots ------------------------------------------------------------
    def maybe_save(self, env_step: int, policies: dict[str, torch.nn.Module]) -> bool:
        """Save the learners' weights as a new snapshot when ``save_steps`` have passed since the last; True if one was
        saved.

        :param env_step: the run's env steps so far (all game copies); a ``latest`` pool never saves
        :param policies: learning policy name -> its torch module (the SB3 policy), saved together as one snapshot
        """
        if self.kind == "latest" or env_step - self.last_save < self.save_steps:
            return False
        sid = self.snapshots[-1].id + 1 if self.snapshots else 0
        state = {name: {k: v.detach().clone() for k, v in p.state_dict().items()} for name, p in policies.items()}
        write_tensors(self.folder / f"{sid}.pt", state)
        self.snapshots.append(Snapshot(sid, env_step, elo=self.learner_elo))
        self.last_save = env_step
        return True

    def weights(self, sid: int) -> dict[str, dict[str, torch.Tensor]]:
        """The weights of snapshot ``sid``, by policy (loaded safely: tensors only).

        :param sid: a snapshot's id (:attr:`Snapshot.id`), the name of its ``RUN/pool/SID.pt``
        :return: policy name -> its state dict, on the CPU
        """
        return torch.load(self.folder / f"{sid}.pt", map_location="cpu", weights_only=True)

    def candidates(self) -> list[Snapshot]:
        """The snapshots a draw picks from: the last ``window`` (all with 0)."""
        return self.snapshots[-self.window :] if self.window > 0 else list(self.snapshots)

    # --- choosing opponents ---------------------------------------------------
    def probabilities(self) -> tuple[list[int | None], np.ndarray]:
        """The opponents the next draw picks from (None = the latest weights) and their probabilities."""
        pool = self.candidates()
        if self.kind == "latest" or not pool:
            return [None], np.ones(1)
        ids: list[int | None] = [s.id for s in pool]
        if self.kind == "history":
            p = np.full(len(ids), (1 - self.latest_ratio) / len(ids))
            return [None, *ids], np.concatenate([[self.latest_ratio], p])
        if self.kind == "recent_fraction":
            keep = max(1, int(np.ceil(self.recent_fraction * len(ids))))
            chosen = [None, *ids[-keep:]] if self.anchor else ids[-keep:]
            return chosen, np.full(len(chosen), 1.0 / len(chosen))
        records = [self.anchor_record, *pool] if self.anchor else pool
        weights = np.array([(1.0 - s.learner_win_rate()) ** PFSP_POWER for s in records]) + 1e-6
        return ([None, *ids] if self.anchor else ids), weights / weights.sum()

    def maybe_swap(self, env_step: int, rng: np.random.Generator) -> int | None:
        """Draw a new opponent if ``swap_steps`` have passed; returns the one to play.

        :param env_step: the run's env steps so far (all game copies)
        :param rng: the generator that draws, with the probabilities of :meth:`probabilities`
        :return: the id of the snapshot to play, or None for the paradigm's default opponent
        """
        if self.kind != "latest" and env_step - self.last_swap >= self.swap_steps:
            ids, p = self.probabilities()
            drawn = ids[int(rng.choice(len(ids), p=p))]
            if drawn != self.current:
                self.current, self.current_since = drawn, env_step
            self.last_swap = env_step
        return self.current

    # --- results -------------------------------------------------------------------
    def record(self, score: float, started: int) -> None:
        """The learner scored ``score`` (1 / 0.5 / 0) in a game that ended against the current opponent.

        :param score: the learner's result: 1 win, 0.5 draw, 0 loss; it counts in the learner's win rate, and
            updates the learner's Elo and the current opponent's score and Elo (the frozen team's with ``anchor``)
            if the whole game was against it; against the latest weights (itself) only the win rate
        :param started: the env step the game started at: before ``current_since``, part of it was played against
            the opponent drawn before, so it is credited to neither
        """
        self._recent.append(score)
        if started < self.current_since:
            return
        opponent = next((s for s in self.snapshots if s.id == self.current), None)
        if opponent is None and self.anchor:
            opponent = self.anchor_record
        if opponent is None:  # the latest weights: a game against itself says nothing of its rating
            return
        expected = 1.0 / (1.0 + 10.0 ** ((opponent.elo - self.learner_elo) / 400.0))
        delta = ELO_K * (score - expected)
        self.learner_elo += delta
        opponent.elo -= delta
        opponent.wins += score
        opponent.games += 1

    def win_rate(self) -> float | None:
        """Mean score over the games recorded since the last call (then cleared)."""
        if not self._recent:
            return None
        rate = float(np.mean(self._recent))
        self._recent.clear()
        return rate

    def __post_init__(self) -> None:
        self._recent: list[float] = []

    # --- persistence ---------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """The pool's state, for a checkpoint's state.json (:meth:`restore` puts it back)."""
        return {
            "snapshots": [asdict(s) for s in self.snapshots],
            "learner_elo": self.learner_elo,
            "last_save": self.last_save,
            "last_swap": self.last_swap,
            "current": self.current,
            "current_since": self.current_since,
            "anchor": asdict(self.anchor_record),
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Put back the state :meth:`state` saved.

        :param state: the dict :meth:`state` returned, through a checkpoint's state.json (``anchor`` and
            ``current_since`` may be missing in older checkpoints)
        """
        self.snapshots = [Snapshot(**s) for s in state["snapshots"]]
        self.learner_elo = state["learner_elo"]
        self.last_save, self.last_swap, self.current = state["last_save"], state["last_swap"], state["current"]
        self.current_since = state.get("current_since", self.current_since)
        if "anchor" in state:
            self.anchor_record = Snapshot(**state["anchor"])
