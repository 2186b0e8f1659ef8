import multiprocessing
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch

# Worker processes (the updates' and the env copies' workers, SB3's SubprocVecEnv) start from a forkserver:
# have it import their modules once, so that each worker forks ready instead of importing torch and the project
# for seconds (torch._dynamo: what torch imports when a worker's model makes its first optimizer). What a worker
# runs, and so every check on its results, is the same.
multiprocessing.set_forkserver_preload(
    ["__main__", "torch", "torch._dynamo", "stable_baselines3", "sb3_contrib", "envs", "selfplay.updates"]
    + ["selfplay.games"]
)
# One torch thread, as training, tournaments and reports set: tests that build models and engines directly
# must not depend on which test ran first, nor fight the other core's worker processes with OpenMP threads.
torch.set_num_threads(1)

# Rendering in tests must never open a window.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

TINY = [
    "--set",
    "ppo.n_steps=32",
    "--set",
    "ppo.batch_size=32",
    "--set",
    "ppo.n_epochs=1",
    "--set",
    "ppo.net_arch=16",
    "--workers",
    "1",
    "--no-progress",
]
"""Tiny PPO settings so a whole run takes a second or two (its updates in the test's own process: worker
processes have tests of their own)."""


@pytest.fixture
def tiny():
    return list(TINY)


def _fsync_without_waiting(fd) -> None:
    """``os.fsync``'s refusal of a bad file descriptor, without waiting for the disk (milliseconds a call, and
    the tests make thousands: every checkpoint file, every tournament game's row). What a process reads back,
    the renames that make writes atomic, and a SIGKILLed process's writes are the same without it; only a power
    cut would tell, and no test cuts the power (the tests' own subprocesses still sync)."""
    os.fstat(fd if isinstance(fd, int) else fd.fileno())


@pytest.fixture(scope="session", autouse=True)
def no_disk_sync():
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(os, "fsync", _fsync_without_waiting)
        yield


class Background:
    """Results of pure computations (seeded, no files, a picklable result) that some slow tests check, computed in
    one worker process from the start of the session: they run on the second core while the first core runs the
    other tests, and a test waits only for what is not done yet. A test module lists its computations in a
    ``background_jobs(items)`` function: ``(key, function, args)`` for its tests among the selected ``items``."""

    def __init__(self, jobs: list[tuple[str, Callable, tuple]]):
        keys = [key for key, _, _ in jobs]
        assert len(set(keys)) == len(keys), keys
        self._pool = None
        self._pending: dict[str, Any] = {}
        self._starting = threading.Thread(target=self._start, args=(jobs,), daemon=True)  # the forkserver's
        self._starting.start()  # imports take seconds: not in front of the first test

    def _start(self, jobs) -> None:
        if jobs:
            self._pool = multiprocessing.get_context("forkserver").Pool(1)
            self._pending = {key: self._pool.apply_async(fn, args) for key, fn, args in jobs}

    def result(self, key: str):
        self._starting.join()
        return self._pending[key].get()

    def close(self) -> None:
        self._starting.join()
        if self._pool is not None:
            self._pool.terminate()  # a session cut short does not wait for what is still computing
            self._pool.join()


def selected(items, test) -> list:
    """The selected ``items`` that run the test function ``test``."""
    return [item for item in items if getattr(item, "obj", None) is test]


@pytest.fixture(scope="session", autouse=True)
def background(request):
    """The session's :class:`Background`, started before the first test with every selected module's jobs, in the
    order the modules run."""
    jobs = []
    for module in dict.fromkeys(getattr(item, "module", None) for item in request.session.items):
        plan = getattr(module, "background_jobs", None)
        if callable(plan):
            jobs += plan(request.session.items)
    computing = Background(jobs)
    try:
        yield computing
    finally:
        computing.close()


@pytest.fixture(scope="session")
def lander_runs(tmp_path_factory) -> Path:
    """Two tiny lander runs (sct, fot), trained once for the whole session; do not modify them."""
    from selfplay.cli import main

    root = tmp_path_factory.mktemp("runs")
    assert main(["train", "--paradigm", "sct", "--timesteps", "64", "--out", str(root / "sct"), *TINY]) == 0
    assert main(["train", "--paradigm", "fot", "--timesteps", "64", "--out", str(root / "fot"), *TINY]) == 0
    return root


def run_json(run_dir) -> dict:
    """A run's run.json as the plain JSON on disk (the tests check the file format itself)."""
    import json

    return json.loads((Path(run_dir) / "run.json").read_text())


def killed_after(run_dir: Path, step: int) -> None:
    """Make ``run_dir`` look like a run killed right after its checkpoint ``step``: later checkpoints gone,
    run.json still running."""
    import shutil

    from selfplay.run import checkpoint_steps, write_json

    for later in checkpoint_steps(run_dir):
        if later > step:
            shutil.rmtree(run_dir / "checkpoints" / str(later))
    write_json(run_dir / "run.json", run_json(run_dir) | {"status": "running"})
