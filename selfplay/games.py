"""K copies of a PettingZoo game stepped together, in this process or in worker processes.

Episodes restart on their own (like SB3's VecEnv): when a copy's episode ends
its final observations go into ``infos[k]["terminal_observation"]`` and the
next episode starts at once. Copy ``k``'s ``e``-th episode is seeded with
``episode_seed(base_seed, k, e)``, so the games replay exactly for a given
base seed, whatever runs them.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from typing import Any

import numpy as np
from pettingzoo import ParallelEnv

from envs.registry import get_env
from selfplay.processes import worker_context

StepResult = tuple[list[dict], list[dict], list[bool], list[bool], list[dict]]
"""Per copy: observations, rewards, episode ended, ended by truncation, infos (per seat)."""


def episode_seed(base_seed: int, copy: int, episode: int) -> int:
    """The seed of episode ``episode`` of game copy ``copy``, drawn from ``base_seed``.

    :param base_seed: the games' seed (a run's, a tournament batch's)
    :param copy: the game copy's index, from 0
    :param episode: the episode's number in that copy, from 0
    :return: a seed in [0, 2**32) for ``env.reset(seed=...)``
    """
    return int(np.random.SeedSequence([base_seed, copy, episode]).generate_state(1)[0])


class _Copy:
    """One game copy with its own episode counter."""

    def __init__(self, make: Callable[[], ParallelEnv], base_seed: int, index: int):
        self.env, self.base_seed, self.index, self.episode = make(), base_seed, index, 0

    def reset(self) -> dict:
        """Reset the copy for its next episode (seeded by :func:`episode_seed`); the first observations."""
        obs, _ = self.env.reset(seed=episode_seed(self.base_seed, self.index, self.episode))
        return obs

    def step(self, actions: dict) -> tuple:
        """Step the copy; at the episode's end it starts the next one, the last observation in the info."""
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        ended = not self.env.agents
        info = {"seat_infos": infos}
        if ended:
            info["terminal_observation"] = obs
            self.episode += 1
            obs = self.reset()
        return obs, rewards, ended, ended and not any(terms.values()), info


class Games:
    """``n`` copies of ``make()`` in this process.

    :param make: builds one game (a PettingZoo ``ParallelEnv``), e.g. a :class:`GameFactory`.
    :param n: copies.
    :param base_seed: every copy's episode seeds are drawn from it (:func:`episode_seed`).
    """

    def __init__(self, make: Callable[[], ParallelEnv], n: int, base_seed: int):
        self.copies = [_Copy(make, base_seed, k) for k in range(n)]
        self.n = n
        self._describe(self.copies[0].env)

    def _describe(self, env: ParallelEnv) -> None:
        self.seats = list(env.possible_agents)
        self.observation_spaces = {s: env.observation_space(s) for s in self.seats}
        self.action_spaces = {s: env.action_space(s) for s in self.seats}

    def reset(self) -> list[dict]:
        """Reset every copy; their first observations, by seat."""
        return [c.reset() for c in self.copies]

    def step(self, actions: list[dict]) -> StepResult:
        """Step every copy with its actions; (observations, rewards, ended, truncated, infos), one per copy. A copy
        whose episode ended starts the next one at once; its last observation is in
        ``infos[k]["terminal_observation"]``.

        :param actions: one dict per copy, in copy order: seat -> its action
        """
        out = [c.step(a) for c, a in zip(self.copies, actions)]
        return tuple(list(x) for x in zip(*out))  # type: ignore[return-value]  # five lists: mypy cannot count them

    def close(self) -> None:
        """Close every copy's env."""
        for c in self.copies:
            c.env.close()


def _worker(remote, make: Callable[[], ParallelEnv], base_seed: int, indices: list[int]) -> None:
    """Step a block of copies (``indices``) for the parent: ``step`` with their actions, ``reset``, ``close``."""
    copies = [_Copy(make, base_seed, k) for k in indices]
    try:
        while True:
            cmd, payload = remote.recv()
            if cmd == "step":
                remote.send([c.step(a) for c, a in zip(copies, payload)])
            elif cmd == "reset":
                remote.send([c.reset() for c in copies])
            else:
                break
    except (EOFError, KeyboardInterrupt):
        pass
    finally:
        for c in copies:
            c.env.close()
        remote.close()


def default_processes(n: int) -> int:
    """Processes that step ``n`` copies: one per core this process may run on, at most one per copy.

    :param n: game copies to step
    """
    return max(1, min(n, len(os.sched_getaffinity(0))))


class SubprocGames(Games):
    """The same interface with the copies in contiguous blocks, one block per process: this process steps the
    first block while a worker process steps each other one, so the copies step on every core at once. Each
    copy is the same game with the same seeds wherever it runs: the results are :class:`Games`' to the bit.

    :param make: builds one game; picklable, since every worker gets it (:mod:`selfplay.processes`), e.g. a
        :class:`GameFactory`.
    :param n: copies.
    :param base_seed: every copy's episode seeds are drawn from it (:func:`episode_seed`).
    :param processes: processes the copies are split over, this one included (None: :func:`default_processes`);
        at most ``n``; 1 starts no worker.
    """

    def __init__(self, make: Callable[[], ParallelEnv], n: int, base_seed: int, processes: int | None = None):
        blocks = [b.tolist() for b in np.array_split(np.arange(n), min(n, processes or default_processes(n)))]
        self.blocks = blocks
        self.copies = [_Copy(make, base_seed, k) for k in blocks[0]]
        self.n = n
        self._describe(self.copies[0].env)
        ctx = worker_context()
        self.remotes, self.processes = [], []
        for block in blocks[1:]:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, make, base_seed, block), daemon=True)
            proc.start()
            child.close()
            self.remotes.append(parent)
            self.processes.append(proc)

    def reset(self) -> list[dict]:
        """As :meth:`Games.reset`, each block in its process."""
        for r in self.remotes:
            r.send(("reset", None))
        return [*super().reset(), *(obs for r in self.remotes for obs in r.recv())]

    def step(self, actions: list[dict]) -> StepResult:
        """As :meth:`Games.step`, each block in its process (this one's while the workers step theirs).

        :param actions: one dict per copy, in copy order: seat -> its action
        """
        for r, block in zip(self.remotes, self.blocks[1:]):
            r.send(("step", actions[block[0] : block[-1] + 1]))
        out = [c.step(a) for c, a in zip(self.copies, actions)]
        out += [result for r in self.remotes for result in r.recv()]
        return tuple(list(x) for x in zip(*out))  # type: ignore[return-value]  # five lists: mypy cannot count them

    def close(self) -> None:
        """Close the copies and end the worker processes."""
        super().close()
        for r in self.remotes:
            with contextlib.suppress(BrokenPipeError, OSError):
                r.send(("close", None))
        for p in self.processes:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()


def make_games(make: Callable[[], ParallelEnv], n: int, base_seed: int, vec: str = "dummy") -> Games:
    """``n`` copies of ``make()``, in this process (``vec="dummy"``) or in blocks over every core (``"subproc"``).

    :param make: builds one game.
    :param n: copies.
    :param base_seed: every copy's episode seeds are drawn from it (:func:`episode_seed`).
    :param vec: dummy or subproc.
    """
    return (SubprocGames if vec == "subproc" else Games)(make, n, base_seed)


class GameFactory:
    """Picklable ``make()`` for worker processes: a registry env name plus options.

    :param env_name: registry name of the game (``envs.registry``): ``lander`` or ``racing``.
    :param options: keyword arguments of the game's ``make`` (``TrainConfig.env_options``); copied.
    """

    def __init__(self, env_name: str, options: dict[str, Any]):
        self.env_name, self.options = env_name, dict(options)

    def __call__(self) -> ParallelEnv:
        return get_env(self.env_name).make(**self.options)
