import functools
import multiprocessing
import os
import pickle
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import filelock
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
def quick_tsne():
    """The lander report's t-SNE on 80 sampled steps per network and its 250 early-exaggeration iterations only
    (the defaults, 1000 and 1000, take seconds a network): every report the tests build still draws its map, from
    the same code; only the embedding's polish is skipped."""
    from selfplay.commands.reports.lander import representations

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(representations, "TSNE_POINTS", 80)
        mp.setattr(representations, "TSNE_ITERATIONS", 250)
        yield


@pytest.fixture(scope="session", autouse=True)
def field_docs_read_once():
    """``selfplay.commands.cli.main`` builds its parser on every call, and the parser reads the configs' field
    docstrings from their modules' source (``ast``), tens of milliseconds for each of the suite's hundreds of
    commands: the source is the same for the whole session, so each is read once (a copy handed out every time)."""
    from selfplay.commands import cli

    read = functools.cache(cli.field_docs)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cli, "field_docs", lambda module, name: dict(read(module, name)))
        yield


def pytest_collection_modifyitems(items) -> None:
    """The tests marked ``slow`` first, the longest first (``slow(SECONDS)``: about how long it takes on an idle
    core; unmarked with a number, 10), the rest in file order. pytest-xdist's ``--dist=load`` with
    ``--maxschedchunk=1`` (pyproject.toml) hands tests out in this order, one at a time, to whichever process is
    idle, so the long ones start early on every process and the short ones fill the gaps, and the processes finish
    together instead of one waiting for the other's last long test. (Without the chunk limit, xdist hands each
    process a block of consecutive tests first: one process got every slow test.)"""

    def order(item) -> tuple[bool, float]:
        slow = item.get_closest_marker("slow")
        return slow is None, -(slow.args[0] if slow is not None and slow.args else 10)

    items.sort(key=order)


class SharedJobs:
    """Slow, self-contained parts of some tests (a seeded computation, or commands writing into their own folder),
    each computed once per session: by the first test process that asks for it, while any other that asks waits for
    it (a file lock) and reads its result (pickled into the session's shared folder); each process keeps what it
    read for its later tests. A test module lists its parts in a ``shared_jobs(items, folders)`` function:
    ``(key, function, args)`` for its tests among the selected ``items``, any folder a part writes into taken from
    ``folders`` (:class:`SharedFolders`), so that every process plans the same arguments. The tests run in parallel
    processes (pytest-xdist, ``-n auto`` in pyproject.toml), so these parts share the cores like any test.

    :param jobs: ``(key, function, args)`` of every part the session's tests may ask for.
    :param root: the folder all test processes of the session share, for the results and their locks.
    """

    def __init__(self, jobs: list[tuple[str, Callable, tuple]], root: Path):
        keys = [key for key, _, _ in jobs]
        assert len(set(keys)) == len(keys), keys
        self._jobs = {key: (fn, args) for key, fn, args in jobs}
        self._files = {key: root / (re.sub(r"[^\w-]+", "_", key) + ".pickle") for key in keys}
        assert len(set(self._files.values())) == len(keys), self._files
        self._results: dict[str, Any] = {}

    def result(self, key: str):
        if key not in self._results:
            done = self._files[key]
            with filelock.FileLock(f"{done}.lock"):
                if not done.exists():
                    fn, args = self._jobs[key]
                    part = done.with_name(f"{done.name}.part")
                    part.write_bytes(pickle.dumps(fn(*args)))
                    part.replace(done)
                self._results[key] = pickle.loads(done.read_bytes())
        return self._results[key]


class SharedFolders:
    """The folders a ``shared_jobs`` plan gives its parts: ``mktemp(name)`` is the same folder in every test process
    of the session (one of them runs the part, the others read what it wrote).

    :param root: the folder all test processes of the session share.
    """

    def __init__(self, root: Path):
        self.root = root
        self.given: set[str] = set()

    def mktemp(self, name: str) -> Path:
        assert name not in self.given, f"a second shared folder named {name!r}"
        self.given.add(name)
        path = self.root / name
        path.mkdir(exist_ok=True)
        return path


def selected(items, test) -> list:
    """The selected ``items`` that run the test function ``test``."""
    return [item for item in items if getattr(item, "obj", None) is test]


@pytest.fixture(scope="session")
def shared(request, tmp_path_factory):
    """The session's :class:`SharedJobs`, with every selected module's jobs."""
    base = tmp_path_factory.getbasetemp()  # under pytest-xdist, each process's own folder in the session's
    root = (base.parent if "PYTEST_XDIST_WORKER" in os.environ else base) / "shared"
    root.mkdir(exist_ok=True)
    folders = SharedFolders(root)
    jobs = []
    for module in dict.fromkeys(getattr(item, "module", None) for item in request.session.items):
        plan = getattr(module, "shared_jobs", None)
        if callable(plan):
            jobs += plan(request.session.items, folders)
    return SharedJobs(jobs, root)


@pytest.fixture(scope="session")
def lander_runs(tmp_path_factory) -> Path:
    """Two tiny lander runs (sct, fot), trained once for the whole session; do not modify them."""
    from selfplay.commands.cli import main

    root = tmp_path_factory.mktemp("runs")
    assert main(["train", "--paradigm", "sct", "--timesteps", "64", "--out", str(root / "sct"), *TINY]) == 0
    assert main(["train", "--paradigm", "fot", "--timesteps", "64", "--out", str(root / "fot"), *TINY]) == 0
    return root


def run_files(run: Path) -> dict[str, bytes]:
    """What a run wrote that must not depend on a kill: every checkpoint file, a league's members and starting
    weights, the logs without wall times."""
    import zipfile

    import pandas as pd

    found = {}
    for path in sorted([*run.glob("checkpoints/*/*"), *run.glob("league/*/*")]):  # a league's members and start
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
