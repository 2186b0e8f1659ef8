"""Worker processes that start at once: forked from a server process that has imported torch, SB3 and the games.

A fresh interpreter spends seconds importing torch and Stable-Baselines3, and seconds more on ``torch._dynamo``,
which torch's optimizers import when the first one is built. Every worker this toolkit starts (update workers,
game copies, an experiment's trainings, tournament workers on a GPU) comes from multiprocessing's ``forkserver``
with those modules preloaded, so a process pays for them once, when its first worker starts, and each worker
after that is a fork of the server. The server is a fresh interpreter that has only imported modules (no torch
op has run, so no thread pool a child would inherit half-held); workers are never forked from the caller, which
may hold threads (progress displays, torch's pools): the reason SB3's ``SubprocVecEnv`` uses ``forkserver`` too.
"""

from __future__ import annotations

import multiprocessing as mp
from multiprocessing.context import ForkServerContext

PRELOAD = ["__main__", "torch", "torch._dynamo", "stable_baselines3", "selfplay.updates", "selfplay.games"]
"""What the server imports before it forks any worker (``__main__``: the caller's script, as multiprocessing's
default preload)."""


def worker_context(*modules: str) -> ForkServerContext:
    """The ``forkserver`` context that starts this toolkit's worker processes, preloading :data:`PRELOAD`.

    :param modules: more modules the server imports, where the workers' code needs them (e.g. a command's);
        heeded only if this process's server has not started yet (the workers import them on their own then)
    :return: a context for ``Process``, ``Pipe``, ``Queue`` and ``ProcessPoolExecutor(mp_context=...)``
    """
    context = mp.get_context("forkserver")
    context.set_forkserver_preload([*PRELOAD, *modules])
    return context
