"""The package builds as an sdist and a wheel that twine accepts, and the wheel alone (no checkout) runs."""

import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(args: list[str], **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, check=True, **kwargs)


@pytest.mark.slow(40)
def test_the_wheel_alone_installs_and_trains_and_plays(tmp_path):
    dist = tmp_path / "dist"
    # --no-isolation: the build backend installed beside the tests (setuptools), not one fetched for the build
    _run([sys.executable, "-m", "build", "--sdist", "--wheel", "--no-isolation", "--outdir", str(dist), str(ROOT)])
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    wheel, sdist = dist / f"selfplay-{version}-py3-none-any.whl", dist / f"selfplay-{version}.tar.gz"
    assert wheel.is_file() and sdist.is_file()
    assert "PASSED" in _run([sys.executable, "-m", "twine", "check", "--strict", str(wheel), str(sdist)]).stdout
    names = zipfile.ZipFile(wheel).namelist()
    for package in ("selfplay", "envs", "tournaments"):
        assert f"{package}/__init__.py" in names
    assert not any(n.startswith(("tests/", "benchmarks/")) for n in names)

    # The wheel's files only, in a folder of their own; its dependencies are this environment's.
    target = tmp_path / "site"
    _run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)])
    elsewhere = tmp_path / "work"
    elsewhere.mkdir()
    env = os.environ | {"PYTHONPATH": str(target)}
    where = _run(
        [sys.executable, "-c", "import selfplay, envs, tournaments; print(selfplay.__file__)"], cwd=elsewhere, env=env
    )
    assert Path(where.stdout.strip()).is_relative_to(target)  # not the checkout's
    selfplay = [sys.executable, str(target / "bin" / "selfplay")]
    assert f"selfplay {version}" in _run([*selfplay, "--version"], cwd=elsewhere, env=env).stdout
    assert "train" in _run([*selfplay, "--help"], cwd=elsewhere, env=env).stdout
    _run([*selfplay, "train", "--timesteps", "256", "--no-progress"], cwd=elsewhere, env=env)
    assert (elsewhere / "runs" / "lander_sct_s0" / "checkpoints" / "256").is_dir()
    _run([*selfplay, "play", "--no-gif"], cwd=elsewhere, env=env)
