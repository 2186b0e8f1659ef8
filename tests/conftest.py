import functools
import multiprocessing
import os
import threading
import traceback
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


@pytest.fixture(scope="session", autouse=True)
def field_docs_read_once():
    """``selfplay.cli.main`` builds its parser on every call, and the parser reads the configs' field docstrings
    from their modules' source (``ast``), tens of milliseconds for each of the suite's hundreds of commands: the
    source is the same for the whole session, so each is read once (a copy handed out every time)."""
    from selfplay import cli

    read = functools.cache(cli.field_docs)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cli, "field_docs", lambda module, name: dict(read(module, name)))
        yield


def _work(jobs: list[tuple[str, Callable, tuple]], results) -> None:
    """The background worker: every job in order, each result (or the error's traceback) sent as it is done.
    It yields the CPU to the tests running meanwhile (niceness 10): those that keep both cores busy (worker
    processes, a Ray cluster) are not slowed by it, and its jobs, needed later, use the time the tests leave."""
    os.nice(10)
    for key, fn, args in jobs:
        try:
            results.send((key, True, fn(*args)))
        except BaseException as e:  # the test that reads this result fails with it
            results.send((key, False, "".join(traceback.format_exception(e))))
    results.close()


class Background:
    """Slow, self-contained parts of some tests (a seeded computation, or commands writing into their own folder;
    a picklable result), computed in one worker process from the start of the session: they run on the second
    core while the first core runs the other tests, and a test waits only for what is not done yet. A test module
    lists its parts in a ``background_jobs(items, tmp_path_factory)`` function: ``(key, function, args)`` for its
    tests among the selected ``items``, in the order they are needed."""

    def __init__(self, jobs: list[tuple[str, Callable, tuple]]):
        keys = [key for key, _, _ in jobs]
        assert len(set(keys)) == len(keys), keys
        self._process: Any = None
        self._started = threading.Event()
        self._results: dict[str, tuple[bool, Any]] = {}
        self._arrived = threading.Condition()
        self._ended, self._why = not jobs, ""
        # the worker forks from the forkserver, whose imports take seconds: not in front of the first test
        threading.Thread(target=self._run, args=(jobs,), daemon=True).start()

    def _run(self, jobs) -> None:
        try:
            if not jobs:
                return
            ctx = multiprocessing.get_context("forkserver")
            mine, theirs = ctx.Pipe(duplex=False)
            self._process = ctx.Process(target=_work, args=(jobs, theirs), name="tests-background")  # not a
            self._process.start()  # daemon: its jobs may start worker processes of their own
            self._started.set()
            theirs.close()
            while True:
                key, ok, value = mine.recv()
                with self._arrived:
                    self._results[key] = (ok, value)
                    self._arrived.notify_all()
        except EOFError:  # the worker is done (or died)
            pass
        except BaseException as e:
            self._why = "".join(traceback.format_exception(e))
        finally:
            self._started.set()
            with self._arrived:
                self._ended = True
                self._arrived.notify_all()

    def result(self, key: str):
        with self._arrived:
            self._arrived.wait_for(lambda: key in self._results or self._ended)
        if key not in self._results:
            raise RuntimeError(f"the background worker ended without computing {key!r}\n{self._why}")
        ok, value = self._results[key]
        if not ok:
            raise RuntimeError(f"the background job {key!r} failed:\n{value}")
        return value

    def close(self) -> None:
        self._started.wait()
        if self._process is not None and self._process.is_alive():
            self._process.terminate()  # a session cut short does not wait for what is still computing
        if self._process is not None:
            self._process.join()


def selected(items, test) -> list:
    """The selected ``items`` that run the test function ``test``."""
    return [item for item in items if getattr(item, "obj", None) is test]


@pytest.fixture(scope="session", autouse=True)
def background(request, tmp_path_factory):
    """The session's :class:`Background`, started before the first test with every selected module's jobs, in the
    order the modules run."""
    jobs = []
    for module in dict.fromkeys(getattr(item, "module", None) for item in request.session.items):
        plan = getattr(module, "background_jobs", None)
        if callable(plan):
            jobs += plan(request.session.items, tmp_path_factory)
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


def run_files(run: Path) -> dict[str, bytes]:
    """What a run wrote that must not depend on a kill: every checkpoint file, the logs without wall times."""
    import zipfile

    import pandas as pd

    found = {}
    for path in sorted(run.glob("checkpoints/*/*")):
        name = str(path.relative_to(run))
        if path.suffix == ".zip":
            with zipfile.ZipFile(path) as z:  # the weights and optimiser state (the zip's data holds a timestamp)
                found |= {f"{name}:{part}": z.read(part) for part in ("policy.pth", "policy.optimizer.pth")}
        else:
            found[name] = path.read_bytes()
    for path in sorted(run.glob("logs/*/progress.csv")):
        df = pd.read_csv(path).drop(columns=["time/fps", "time/time_elapsed"])
        found[str(path.relative_to(run))] = df[sorted(df)].to_csv().encode()  # SB3 orders new columns as a set
    return found


def match_table(folder: Path) -> Any:
    """The match table, one row per game by key, without the wall clock and the run folders' paths."""
    import json

    import pandas as pd

    rows = [json.loads(line) for line in next(folder.glob("matches_*.jsonl")).read_text().splitlines()]
    return pd.DataFrame(rows).drop(columns=["seconds", "run_a", "run_b"]).set_index("game").sort_index()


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
    write_json(
        run_dir / "run.json", run_json(run_dir) | {"status": "running", "checkpoints": checkpoint_steps(run_dir)}
    )
