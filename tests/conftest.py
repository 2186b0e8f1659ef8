import os
from pathlib import Path

import pytest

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
