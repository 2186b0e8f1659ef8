import shutil
from pathlib import Path

import pytest

from selfplay.cli import main

TINY = ["--set", "ppo.n_steps=32", "--set", "ppo.batch_size=32", "--set", "ppo.n_epochs=1", "--set", "ppo.net_arch=16",
        "--no-progress"]


@pytest.fixture(scope="session")
def lander_runs(tmp_path_factory) -> Path:
    """Two tiny lander runs (sct, fot), trained once for the whole session."""
    root = tmp_path_factory.mktemp("runs")
    assert main(["train", "--paradigm", "sct", "--timesteps", "64", "--out", str(root / "sct"), *TINY]) == 0
    assert main(["train", "--paradigm", "fot", "--timesteps", "64", "--out", str(root / "fot"), *TINY]) == 0
    return root


@pytest.fixture
def runs(lander_runs, tmp_path) -> Path:
    """A private copy of the session's runs, safe to modify."""
    dst = tmp_path / "runs"
    shutil.copytree(lander_runs, dst)
    return dst
