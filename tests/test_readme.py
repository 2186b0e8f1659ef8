"""The README's command lines run as written, in order: the quickstart's main job twice, then "## Commands".

Budgets are cut to tiny ones (flags appended or overridden; an experiment file is copied with its budget
lines cut), nothing else is changed.
"""

import contextlib
import glob
import io
import os
import re
import shlex
from collections.abc import Callable
from pathlib import Path

import pytest

from selfplay.commands.cli import main
from tests.conftest import TINY, selected

README = Path(__file__).resolve().parents[1] / "README.md"
TIMESTEPS = 64


def _bash_block(section: str) -> str:
    """The first ```bash block after the heading ``section``."""
    text = README.read_text()
    start = text.index(f"\n{section}\n")
    return text[start:].split("```bash\n", 1)[1].split("```", 1)[0]


def quickstart_commands() -> list[list[str]]:
    parts = [p.strip() for p in _bash_block("## Quickstart").split("&&")]
    return [shlex.split(p)[1:] for p in parts if p.startswith(".venv/bin/selfplay ")]


def commands_block() -> list[list[str]]:
    lines = [line.strip() for line in _bash_block("## Commands").splitlines()]
    return [shlex.split(line, comments=True)[1:] for line in lines if line.startswith("selfplay")]


def _put(argv: list[str], flag: str, value: str) -> None:
    if flag in argv:
        argv[argv.index(flag) + 1] = value
    else:
        argv += [flag, value]


TINY_EXPERIMENT = {
    "timesteps = 8192": f"timesteps = {TIMESTEPS}",
    "[train.ppo]\nn_steps = 512": "[train.env_options]\nmax_cycles = 40\n\n[train.ppo]\nn_steps = 32\nbatch_size = 32\n"
    "n_epochs = 1\nnet_arch = [16]",
    "timesteps = 24000": f"timesteps = {TIMESTEPS}",  # the clone arm's own budget
    "seeds = 4": "seeds = 1\nanchor_seeds = 1\nbootstrap = 20",  # the tournament's seeds, its ratings' resamples
}
"""Budget lines of experiments/quickstart.toml and their tiny versions."""


def tiny_experiment(path: str, folder: Path) -> str:
    """A copy of the experiment file ``path`` in ``folder`` (same name, so the same run folders) on a tiny budget."""
    text = (README.parent / path).read_text()
    for line, tiny in TINY_EXPERIMENT.items():
        assert line in text, f"{path} no longer has the line {line!r}: update TINY_EXPERIMENT"
        text = text.replace(line, tiny)
    folder.mkdir(exist_ok=True)
    (folder / Path(path).name).write_text(text)
    return str(folder / Path(path).name)


def tiny_budget(argv: list[str], tiny_ppo: list[str]) -> list[str]:
    """``argv`` with the shell's globbing and tiny budgets: what the README runs, in seconds."""
    argv = [m for a in argv for m in (sorted(glob.glob(a)) or [a] if any(c in a for c in "*?[") else [a])]
    argv = [re.sub(r"@\d+", f"@{TIMESTEPS}", a) for a in argv]  # the one checkpoint a tiny run has
    command = argv[0] if argv else ""
    if command == "train" and "--resume" not in argv:
        _put(argv, "--timesteps", str(TIMESTEPS))
        if "imitate" not in argv:  # an imitation run checkpoints after each of its rounds, none other
            _put(argv, "--checkpoints", str(TIMESTEPS))
        argv += tiny_ppo
    elif command == "train":
        argv.append("--no-progress")
    elif command == "tournament":
        _put(argv, "--seeds", "1")
        _put(argv, "--bootstrap", "20")
        argv.append("--no-progress")
    elif command == "report":
        _put(argv, "--episodes", "2")
        argv.append("--no-progress")
    elif command == "exploit":
        _put(argv, "--timesteps", str(TIMESTEPS))
        _put(argv, "--seeds", "1")
        _put(argv, "--games", "1")
        argv += [a for k, a in enumerate(tiny_ppo) if a == "--set" or tiny_ppo[k - 1] == "--set"] + ["--no-progress"]
    elif command == "experiment":
        argv = [argv[0], tiny_experiment(argv[1], Path("tiny")), *argv[2:], "--no-progress"]
    return argv


def test_readme_commands_are_found():
    assert [c[0] for c in quickstart_commands()] == ["experiment"]
    assert [c[0] for c in commands_block()] == [
        "--help",
        "train",
        "train",
        "train",
        "tournament",
        "report",
        "play",
        "play",
        "exploit",
    ]


def test_ci_runs_the_readmes_test_command_verbatim():
    ci = (README.parent / ".ci" / "run").read_text().strip().splitlines()[-1]
    blocks = [b.split("```", 1)[0].strip() for b in README.read_text().split("```bash\n")[1:]]
    assert ci in blocks
    steps = ["ruff check .", "ruff format --check .", "mypy", "python -m pytest"]  # lint and types before the tests
    assert [ci.index(step) for step in steps] == sorted(ci.index(step) for step in steps)


def run_the_readme(folder: Path) -> tuple[Path, list[tuple[str, list[str], int, str, str]]]:
    """The README's commands run in order in ``folder``, as its shell would: the quickstart's main job twice
    ("first", "again"), then "## Commands" ("commands"); (stage, argv, exit code, stdout, stderr) for each, up to
    the first that fails. Computed once for the tests that share it (tests/conftest.py): half a minute of commands."""
    here = Path.cwd()
    os.chdir(folder)
    ran = []
    try:
        for stage, commands in (("first", quickstart_commands()), ("again", quickstart_commands())):
            ran += [(stage, argv) for argv in commands]
        ran += [("commands", argv) for argv in commands_block()]
        for k, (stage, argv) in enumerate(ran):
            out, err = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                code = main(tiny_budget(argv, list(TINY)))
            ran[k] = (stage, argv, code, out.getvalue(), err.getvalue())
            if code:
                return folder, ran[: k + 1]
    finally:
        os.chdir(here)
    return folder, ran


def shared_jobs(items, folders) -> list[tuple[str, Callable, tuple]]:
    test = test_readme_commands_run_in_order_and_the_main_job_reruns
    return [("readme commands", run_the_readme, (folders.mktemp("readme"),))] if selected(items, test) else []


@pytest.mark.slow
def test_readme_commands_run_in_order_and_the_main_job_reruns(shared):
    folder, ran = shared.result("readme commands")
    for stage, argv, code, _, err in ran:
        assert code == 0, (stage, argv, err)
    assert [(stage, argv) for stage, argv, *_ in ran] == [
        *(("first", argv) for argv in quickstart_commands()),
        *(("again", argv) for argv in quickstart_commands()),
        *(("commands", argv) for argv in commands_block()),
    ]
    again = "".join(out for stage, _, _, out, _ in ran if stage == "again")
    # the finished runs are skipped and no game is played twice
    assert "9 runs in runs/experiments/quickstart, 9 finished, 0 to train" in again
    assert "tournament: 0 games played" in again
    for stage, argv, _, _, err in ran:
        if stage == "commands" and argv[0] == "tournament":
            assert "skipping runs/experiments: not a run" in err
    for path in (
        "runs/experiments/quickstart/report/report.html",
        "runs/lander_fot_s0/run.json",
        "runs/report_sct_fot/report.html",
        "runs/play/race.gif",
        "runs/play/match.mp4",
        "runs/exploit_sct/exploit.json",
    ):
        assert (folder / path).is_file(), path
