"""``selfplay experiment``: a tiny comparison end to end, no retraining, kill and resume, bad files refused."""

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest

from selfplay.commands.cli import main
from selfplay.run import checkpoint_steps
from tests.conftest import match_table, run_files, selected
from tournaments.matches import PolicyCache
from tournaments.players import expand_runs

ROOT = Path(__file__).resolve().parents[3]
TINY_TRAIN = """
[train]
checkpoint_fractions = [0, 0.5, 1]
[train.env_options]
max_cycles = 40
[train.ppo]
n_steps = 32
batch_size = 32
n_epochs = 1
net_arch = [16]
"""


def experiment_file(tmp_path: Path, body: str, name: str = "tiny.toml") -> Path:
    path = tmp_path / name
    path.write_text(f'out = "{tmp_path / "exp"}"\n' + body)
    return path


TWO_ARMS = (
    """
env = "lander"
seeds = [0, 1]
timesteps = 96
"""
    + TINY_TRAIN.replace("[0, 0.5, 1]", "[0, 1]")  # two checkpoints a run: 16 players, not 24 (a third the games)
    + """
[arms.alone]
paradigm = "single"
[arms.sct]
paradigm = "sct"
init = "alone"
[tournament]
anchors = ["random"]
seeds = 1
anchor_seeds = 2
bootstrap = 20
"""
)


def checkpoint_times(exp: Path) -> dict[str, float]:
    return {str(p.relative_to(exp)): p.stat().st_mtime_ns for p in exp.glob("*_s*/checkpoints/*/*.zip")}


@pytest.mark.slow
def test_tiny_experiment_end_to_end_and_a_second_run_trains_nothing(tmp_path, capsys):
    path = experiment_file(tmp_path, TWO_ARMS)
    assert main(["experiment", str(path), "--jobs", "1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "4 runs" in out and "0 finished, 4 to train" in out
    exp = tmp_path / "exp"
    for run in ("alone_s0", "alone_s1", "sct_s0", "sct_s1"):
        assert json.loads((exp / run / "run.json").read_text())["status"] == "finished"
    sct = json.loads((exp / "sct_s1" / "run.json").read_text())["config"]
    assert sct["seed"] == 1 and sct["init"] == str(exp / "alone_s1")  # each seed starts from its own seed's run
    report = exp / "report"
    h2h = pd.read_csv(report / "tables" / "head_to_head.csv")
    assert list(h2h[["arm_a", "arm_b"]].iloc[0]) == ["alone", "sct"] and h2h["seed_pairs"].iloc[0] == 4
    assert h2h["verdict"].iloc[0] in ("alone beats sct", "sct beats alone", "no detectable difference at this budget")
    ratings = pd.read_csv(report / "tables" / "arm_ratings.csv")
    assert set(ratings["arm"]) == {"alone", "sct"} and (ratings["seeds"] == 2).all()
    curves = pd.read_csv(report / "tables" / "curves.csv")
    assert sorted(curves[curves["arm"] == "sct"]["step"]) == [96, 192]  # sct's step 0 is alone's 96 steps of training
    assert set(pd.read_csv(report / "tables" / "anchors.csv")["anchor"]) == {"random"}
    for figure in ("arm_ratings", "curves", "head_to_head"):
        assert (report / "figures" / f"{figure}.png").stat().st_size > 0
    md = (report / "report.md").read_text()
    assert "Ranked by the mean over seeds" in md and "Not pre-registered: tiny.toml states no [study]" in md
    assert "Holm-corrected over 1 pair p = " in md  # alone vs sct, with its test and its size

    before = checkpoint_times(exp)
    assert main(["experiment", str(path), "--jobs", "1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "4 finished, 0 to train" in out and "0 games played" in out
    assert checkpoint_times(exp) == before
    events = [json.loads(line)["event"] for line in (exp / "experiment.jsonl").read_text().splitlines()]
    assert events.count("finished") == 4 and events.count("found finished") == 4


KILLED = (
    TWO_ARMS.replace("timesteps = 96", "timesteps = 192")
    .replace("checkpoint_fractions = [0, 1]", "checkpoint_fractions = [0, 0.5, 1]")  # a checkpoint to resume from
    # the tournament's games are the end to end test's: here the last checkpoints play (42 games, not 342), and
    # every checkpoint of every run is loaded below as that tournament would load it
    .replace("[tournament]\n", '[tournament]\ncheckpoints = "last"\n')
)
"""The experiment the kill test kills."""


def run_experiment(folder: Path, body: str) -> Path:
    """The experiment ``body`` run in ``folder``, one training at a time in this process (computed once for the
    tests that share it, tests/conftest.py: seconds of training); returns its out folder."""
    assert main(["experiment", str(experiment_file(folder, body)), "--jobs", "1", "--no-progress"]) == 0
    return folder / "exp"


def shared_jobs(items, folders) -> list[tuple[str, Callable, tuple]]:
    if not selected(items, test_killed_experiment_resumes_and_trains_every_run_exactly_once):
        return []
    return [("experiment never killed", run_experiment, (folders.mktemp("never_killed"), KILLED))]


@pytest.mark.slow
def test_killed_experiment_resumes_and_trains_every_run_exactly_once(tmp_path, shared):
    path = experiment_file(tmp_path, KILLED)
    exp = tmp_path / "exp"
    command = [sys.executable, "-m", "selfplay", "experiment", str(path), "--jobs", "2", "--no-progress"]
    proc = subprocess.Popen(command, cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL)
    log = exp / "experiment.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:  # kill once a run is finished and others are not
        if log.exists() and '"finished"' in log.read_text():
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the experiment ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:  # its workers notice the parent is gone and exit
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        pytest.fail("the killed experiment's workers kept running")
    finished_before = {
        run.name: checkpoint_times(exp)
        for run in exp.glob("*_s*")
        if (run / "run.json").exists() and json.loads((run / "run.json").read_text())["status"] == "finished"
    }  # a run killed as it started may hold no run.json yet
    assert 0 < len(finished_before) < 4

    assert main(["experiment", str(path), "--jobs", "2", "--no-progress"]) == 0
    after = checkpoint_times(exp)
    for run in finished_before:  # a run finished before the kill was not trained again
        assert {k: v for k, v in after.items() if k.startswith(run)} == {
            k: v for k, v in finished_before[run].items() if k.startswith(run)
        }
    for run in exp.glob("*_s*"):
        assert json.loads((run / "run.json").read_text())["status"] == "finished"
        assert checkpoint_steps(run) == [0, 96, 192]
        for progress in run.glob("logs/*/progress.csv"):  # every update logged once: no step trained twice
            steps = pd.read_csv(progress)["time/total_timesteps"]
            assert steps.is_monotonic_increasing and steps.is_unique
    players, run_set = expand_runs(sorted(exp.glob("*_s*")), "all", learning_only=True)
    cache = PolicyCache(run_set.records)
    assert len(players) == 3 * 2 * (1 + 2)  # alone's learning side and sct's two, at 3 checkpoints of 2 seeds
    for player in players:  # every checkpoint loads
        for role in player.policies:
            cache.get(player, role)
    assert (exp / "report" / "report.html").exists()
    # the same file never killed, one training at a time in one process: the same checkpoints, logs and tournament
    # games, whatever was killed, whichever worker trained a run and whichever run finished first
    whole = shared.result("experiment never killed")
    for run in sorted(exp.glob("*_s*")):
        mine, theirs = run_files(whole / run.name), run_files(run)
        assert mine.keys() == theirs.keys() and [n for n in mine if mine[n] != theirs[n]] == [], run.name
    pd.testing.assert_frame_equal(match_table(exp / "tournament"), match_table(whole / "tournament"))


@pytest.mark.parametrize(
    "body, message",
    [
        ('env = "chess"\nseeds = [0]\n[arms.a]\nparadigm = "sct"\n', "tiny.toml: env: unknown env 'chess'"),
        ('seeds = [0]\n[arms.a]\nparadigm = "sctt"\n', "tiny.toml: arms.a: "),
        ('seeds = []\n[arms.a]\nparadigm = "sct"\n', "tiny.toml: seeds: needs a non-empty list"),
        ('seeds = [0]\n[arms.a]\nparadigm = "sct"\ninit = "base"\n', "tiny.toml: arms.a.init: no arm 'base'"),
        ('seeds = [0]\n[arms.a]\nparadigm = "sct"\ninit = "b"\n[arms.b]\nparadigm = "sct"\ninit = "a"\n', "loops"),
        (
            'seeds = [0]\n[arms.a]\nparadigm = "sct"\n[tournament]\nanchors = ["rook"]\n',
            "tiny.toml: tournament.anchors: unknown scripted player 'rook'",
        ),
        ('seeds = [0]\nbudget = 3\n[arms.a]\nparadigm = "sct"\n', "tiny.toml: budget: unknown key"),
        ("seeds = [0\n", "tiny.toml is not valid TOML"),
        (
            'seeds = [0, 7]\n[study]\ntuning_seeds = [7]\n[arms.a]\nparadigm = "sct"\n',
            "tiny.toml: study: the reported seeds [7] are tuning seeds too",
        ),
        ('seeds = [0]\n[study]\nbudget = 1\n[arms.a]\nparadigm = "sct"\n', "tiny.toml: study.budget: unknown key"),
        ('seeds = [0]\n[study]\ntuning_seeds = "7"\n[arms.a]\nparadigm = "sct"\n', "study.tuning_seeds: needs a list"),
        ('seeds = [0]\n[report]\nbootstrap = 200\n[arms.a]\nparadigm = "sct"\n', "tiny.toml: report: unknown key"),
    ],
)
def test_bad_experiment_files_are_refused_in_one_line_before_anything_starts(tmp_path, capsys, body, message):
    path = experiment_file(tmp_path, body)
    assert main(["experiment", str(path), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "exp").exists()


def test_a_run_folder_of_another_config_is_refused_before_training(tmp_path, capsys):
    path = experiment_file(tmp_path, TWO_ARMS)
    other = TWO_ARMS.replace("timesteps = 96", "timesteps = 64")
    assert (
        main(
            [
                "train",
                "--paradigm",
                "single",
                "--timesteps",
                "32",
                "--out",
                str(tmp_path / "exp" / "alone_s0"),
                "--no-progress",
                "--workers",
                "1",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["experiment", str(experiment_file(tmp_path, other, "other.toml")), "--no-progress"]) == 2
    assert "holds a run of another config" in capsys.readouterr().err
    assert not (tmp_path / "exp" / "sct_s0").exists() and path.exists()


def test_every_experiment_file_in_the_repo_loads():
    from selfplay.commands.experiment import load_experiment

    files = sorted((ROOT / "experiments").glob("*.toml"))
    assert {f.stem for f in files} >= {"quickstart", "lander_sct_vs_fot", "racing_paradigms", "racing_pixels"}
    for path in files:
        assert load_experiment(path).runs()


@pytest.mark.slow
def test_racing_pixels_experiment_runs_a_tiny_copy_on_the_cpu(tmp_path, capsys):
    """The GPU study's file, its budget cut to seconds: seed 002's CNN-LSTM and KL-penalty PPO end to end."""
    text = (ROOT / "experiments" / "racing_pixels.toml").read_text()
    for line, tiny in {
        "seeds = [0, 1, 2]": "seeds = [0]",
        "timesteps = 100000": "timesteps = 32",
        'obs_type = "pixels"': 'obs_type = "pixels"\nmax_cycles = 16',
        'checkpoints = "all"': 'checkpoints = "last"',
    }.items():
        assert line in text
        text = text.replace(line, tiny)
    text += "\n[train.ppo]\nn_steps = 16\nbatch_size = 16\nn_epochs = 1\nlstm_hidden_size = 8\n"
    path = experiment_file(tmp_path, text, "racing_pixels.toml")
    assert main(["experiment", str(path), "--jobs", "1", "--no-progress", "--device", "cpu"]) == 0
    runs = sorted(p.name for p in (tmp_path / "exp").glob("*_s0"))
    assert runs == ["alternating_s0", "sct_s0", "selfplay_s0", "single_s0"]
    algos = {r["algo"] for r in json.loads((tmp_path / "exp" / "sct_s0" / "run.json").read_text())["policies"].values()}
    assert algos == {"recurrent_ppo_klpen"}
    assert set(pd.read_csv(tmp_path / "exp" / "report" / "tables" / "arm_ratings.csv")["arm"]) == {
        "single",
        "alternating",
        "selfplay",
        "sct",
    }


def test_the_report_opens_with_the_pre_registration_and_flags_tuning_seeds_it_reports(tmp_path):
    from selfplay.commands.experiment import load_experiment
    from selfplay.commands.reports.experiment import _preregistration

    body = 'seeds = [0, 7]\n[study]\nhypothesis = "sct beats fot."\nprimary_metric = "head to head"\n'
    clean = load_experiment(experiment_file(tmp_path, body + 'tuning_seeds = [100]\n[arms.a]\nparadigm = "sct"\n'))
    line = _preregistration(clean)
    assert line.startswith("Pre-registered in tiny.toml: hypothesis: sct beats fot; primary metric: head to head;")
    assert line.endswith("tuning seeds [100], none of them reported.")
    body += 'tuning_seeds = [7, 100]\ntuning_seeds_overlap = true\n[arms.a]\nparadigm = "sct"\n'
    assert "of which [7] are reported too" in _preregistration(load_experiment(experiment_file(tmp_path, body)))


ORPHAN_PARENT = """
import os, sys, time
from selfplay.commands.experiment import job_pool

def work(path):
    open(path, "w").write(str(os.getpid()))
    time.sleep(120)

if __name__ == "__main__":
    pool = job_pool(1)
    pool.submit(work, sys.argv[1])
    while not os.path.exists(sys.argv[1]):
        time.sleep(0.05)
    os._exit(0)  # killed: no pool shutdown, the worker is orphaned
"""


@pytest.mark.slow
def test_a_job_pool_worker_ends_when_its_parent_dies(tmp_path):
    """A benchmark or experiment killed mid-run must not leave workers training on (two writers on one run)."""
    script, pid_file = tmp_path / "parent.py", tmp_path / "worker.pid"
    script.write_text(ORPHAN_PARENT)
    subprocess.run([sys.executable, str(script), str(pid_file)], check=True, timeout=120)
    worker = int(pid_file.read_text())
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            return
        time.sleep(0.2)
    os.kill(worker, signal.SIGKILL)
    pytest.fail(f"worker {worker} outlived its parent by 30 s")
