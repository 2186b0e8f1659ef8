"""``--backend ray`` on a local Ray cluster: the same weights and games as the local backend, and a killed Ray
worker's task retried with nothing lost or written twice."""

import json
import os
import signal
import sys
import threading
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest
import torch

from selfplay.commands.cli import main
from tests.conftest import match_table, selected

ROOT = Path(__file__).resolve().parents[2]
TINY_RAY = ROOT / "experiments" / "tiny_ray.toml"
RAY_CPUS = 2


@pytest.fixture(scope="module")
def ray_cluster():
    """A Ray cluster on this machine for the module's tests; the commands use the connection as is."""
    import ray  # the test extra installs it: these tests run in CI, never skipped

    os.environ.setdefault("RAY_worker_niceness", "0")  # as selfplay.cluster.connected starts one
    ray.init(num_cpus=RAY_CPUS, include_dashboard=False, log_to_driver=False, object_store_memory=200 * 2**20)
    yield ray
    ray.shutdown()


def tiny_experiment(folder: Path, *replace: tuple[str, str]) -> Path:
    """A copy of tiny_ray.toml in ``folder``, writing into ``folder``/exp, each ``(old, new)`` of ``replace`` done."""
    folder.mkdir(parents=True, exist_ok=True)
    text = TINY_RAY.read_text()
    for old, new in replace:
        assert old in text, old
        text = text.replace(old, new)
    path = folder / "tiny_ray.toml"
    path.write_text(f'out = "{folder / "exp"}"\n' + text)
    return path


def weights(run: Path) -> dict[str, bytes]:
    """Every checkpoint's network parameters, by checkpoint and policy."""
    found = {}
    for policy in sorted(run.glob("checkpoints/*/*.zip")):
        with zipfile.ZipFile(policy) as z:
            found[str(policy.relative_to(run))] = z.read("policy.pth")
    return found


def kill_first(title: str, ready=lambda: True, timeout: float = 240) -> threading.Thread:
    """A thread that SIGKILLs the first process whose title is ``title`` (a Ray worker running that task) once
    ``ready()``; its ``killed`` attribute holds the pid."""

    def hunt() -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if ready():
                for pid in (int(p) for p in os.listdir("/proc") if p.isdigit()):
                    try:
                        with open(f"/proc/{pid}/cmdline", "rb") as f:
                            name = f.read().split(b"\0")[0].decode(errors="replace")
                    except OSError:
                        continue
                    if name == title:
                        os.kill(pid, signal.SIGKILL)
                        thread.killed = pid  # type: ignore[attr-defined]
                        return
            time.sleep(0.02)

    thread = threading.Thread(target=hunt, daemon=True)
    thread.killed = None  # type: ignore[attr-defined]
    thread.start()
    return thread


def local_experiments(folder: Path) -> Path:
    """tiny_ray.toml run locally into ``folder``/local (``--jobs 1``: in this process), from a process at 2 torch
    threads, as `selfplay experiment` starts on this machine (the tests run with one). Computed once for the tests
    that share it (tests/conftest.py). That ``--jobs 2`` trains what ``--jobs 1`` does is the killed experiment's
    test (tests/selfplay/commands/test_experiment.py)."""
    torch.set_num_threads(2)
    try:
        assert main(["experiment", str(tiny_experiment(folder / "local")), "--jobs", "1", "--no-progress"]) == 0
    finally:
        torch.set_num_threads(1)
    return folder


def shared_jobs(items, folders) -> list[tuple[str, Callable, tuple]]:
    if not selected(items, test_the_ray_backend_trains_and_plays_exactly_what_the_local_one_does):
        return []
    return [("tiny_ray.toml locally", local_experiments, (folders.mktemp("tiny_ray"),))]


@pytest.mark.slow
def test_the_ray_backend_trains_and_plays_exactly_what_the_local_one_does(tmp_path, ray_cluster, shared):
    """At the presets' network size (64x64), whose initialisation (MKL's QR) depends on torch's thread count: the
    local runs start with the threads a fresh process has on 2 cores, Ray's workers with one (OMP_NUM_THREADS)."""
    assert main(["experiment", str(tiny_experiment(tmp_path / "ray")), "--backend", "ray", "--no-progress"]) == 0
    local = shared.result("tiny_ray.toml locally")
    runs = sorted(p.name for p in (local / "local" / "exp").glob("*_s*"))
    assert runs == ["alone_s0", "alone_s1", "sct_s0", "sct_s1"]
    for run in runs:
        mine = weights(local / "local" / "exp" / run)
        assert len(mine) >= 3, run
        assert weights(tmp_path / "ray" / "exp" / run) == mine, run
    tournaments = [match_table(where / "exp" / "tournament") for where in (local / "local", tmp_path / "ray")]
    pd.testing.assert_frame_equal(*tournaments)
    for table in ("arm_ratings", "head_to_head", "run_scores", "anchors"):
        pd.testing.assert_frame_equal(
            *(
                pd.read_csv(where / "exp" / "report" / "tables" / f"{table}.csv")
                for where in (local / "local", tmp_path / "ray")
            )
        )


@pytest.mark.slow
def test_a_killed_ray_worker_is_retried_and_nothing_is_lost_or_written_twice(tmp_path, ray_cluster, lander_runs):
    # a training: killed after its first checkpoint past 0, resumed from it by Ray's retry (one run)
    one_run = (
        ("seeds = [0, 1]\ntimesteps = 96", "seeds = [0]\ntimesteps = 480"),
        ('[arms.sct]\nparadigm = "sct"\ninit = "alone"\n', ""),
    )
    path = tiny_experiment(tmp_path, *one_run)
    run = tmp_path / "exp" / "alone_s0"
    hunter = kill_first("ray::_train_job", ready=lambda: (run / "checkpoints" / "240").exists())
    assert main(["experiment", str(path), "--backend", "ray", "--jobs", "1", "--no-progress"]) == 0
    hunter.join(1)
    assert hunter.killed is not None, "no training was running to be killed"
    for folder in (tmp_path / "exp").glob("*_s*"):
        assert json.loads((folder / "run.json").read_text())["status"] == "finished"
        for progress in folder.glob("logs/*/progress.csv"):  # every update logged once: no step trained twice
            steps = pd.read_csv(progress)["time/total_timesteps"]
            assert steps.is_monotonic_increasing and steps.is_unique
    events = [json.loads(line) for line in (tmp_path / "exp" / "experiment.jsonl").read_text().splitlines()]
    assert [e["event"] for e in events if e["run"] == "alone_s0"] == ["started", "finished"]

    # a chunk of tournament games: killed while it plays, played again, its rows written once
    out = tmp_path / "tournament"
    argv = ["tournament", str(lander_runs / "sct"), str(lander_runs / "fot"), "--anchors", "noop"]
    argv += ["--bootstrap", "20"]  # the games are compared, not the ratings' intervals
    hunter = kill_first("ray::_worker")
    assert main([*argv, "--seeds", "2", "--backend", "ray", "--out", str(out), "--no-progress"]) == 0
    hunter.join(1)
    assert hunter.killed is not None, "no chunk of games was being played to be killed"
    played = match_table(out)
    total = 10 * 2 * 2  # 5 players: every pairing on 2 seeds, both sides (two chunks of 20 games, one a Ray CPU)
    assert len(played) == total and played.index.is_unique
    assert main([*argv, "--seeds", "2", "--workers", "0", "--out", str(tmp_path / "local"), "--no-progress"]) == 0
    pd.testing.assert_frame_equal(played, match_table(tmp_path / "local"))


@pytest.mark.parametrize("command", ["experiment", "tournament"])
def test_without_ray_the_backend_says_how_to_install_it(tmp_path, monkeypatch, capsys, command, lander_runs):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails as if it were not installed
    target = str(tiny_experiment(tmp_path)) if command == "experiment" else str(lander_runs / "sct")
    assert main([command, target, "--backend", "ray", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == "selfplay: error: --backend ray needs Ray: pip install 'selfplay[ray]'\n"
    assert not (tmp_path / "exp").exists()  # nothing written


def test_an_address_without_the_ray_backend_is_refused(tmp_path, capsys):
    assert main(["experiment", str(tiny_experiment(tmp_path)), "--address", "10.0.0.5:6379"]) == 2
    assert "--address is the Ray cluster's address: use it with --backend ray" in capsys.readouterr().err
    assert not (tmp_path / "exp").exists()


def test_an_unreachable_cluster_is_refused_at_once(tmp_path, capsys):
    assert main(["experiment", str(tiny_experiment(tmp_path)), "--backend", "ray", "--address", "127.0.0.1:1"]) == 2
    assert "cannot reach the Ray cluster at 127.0.0.1:1" in capsys.readouterr().err
    assert not (tmp_path / "exp").exists()
