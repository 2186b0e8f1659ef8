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
from multiprocessing import forkserver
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


def start_worker_server() -> None:
    """Start the worker server now, so its imports run beside this process's own (on another core) instead of
    before the first worker; a no-op once it runs. A training calls it before it imports torch."""
    worker_context()
    forkserver.ensure_running()


def optimizers_without_dynamo() -> None:
    """Let torch's optimizers be built, saved and loaded without importing ``torch._dynamo`` (about 2 s here).

    torch wraps ``Optimizer.__init__``, ``state_dict``, ``load_state_dict``, ``zero_grad`` and
    ``add_param_group`` in ``torch._disable_dynamo``, whose wrapper imports ``torch._dynamo`` on its first call
    only to keep ``torch.compile`` out of them, and caches what it made in the wrapped function's
    ``__dynamo_disable``. Nothing here compiles, so this process caches the plain function there instead: a
    training that calls it imports ``torch._dynamo`` only when its first update steps an optimizer, not while it
    builds, saves and loads its models; ``Optimizer.step`` still imports it when an update first runs. Hand-written:
    torch has no switch for it. Call it before any optimizer is built; calling it again changes nothing.
    """
    import torch  # deferred: the CLI imports this module before it decides to import torch

    probe = torch._disable_dynamo(lambda: None)  # the wrapper torch puts around each of them
    for name in ("__init__", "state_dict", "load_state_dict", "zero_grad", "add_param_group"):
        wrapper = getattr(torch.optim.Optimizer, name)
        plain = getattr(wrapper, "__wrapped__", None)
        if plain is not None and wrapper.__code__ is probe.__code__ and not hasattr(plain, "__dynamo_disable"):
            plain.__dynamo_disable = plain
