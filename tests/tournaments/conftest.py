import shutil
from pathlib import Path

import pytest


@pytest.fixture
def runs(lander_runs, tmp_path) -> Path:
    """A private copy of the session's runs, safe to modify."""
    dst = tmp_path / "runs"
    shutil.copytree(lander_runs, dst)
    return dst
