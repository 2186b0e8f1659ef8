"""What every clone of the repository pays for: no large files, paths every OS can check out, carried data within
its budget (benchmarks/carry.py carries only what a resume or a judgement needs)."""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_FILE_BYTES = 5 * 2**20
MAX_CARRIED_BYTES = 25 * 2**20
WINDOWS_UNSAFE = re.compile(r'[:*?"<>|]|[. ]$')  # in any part of a path


@pytest.fixture(scope="module")
def tracked() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [ROOT / name for name in out.decode().split("\0") if name]


def test_no_tracked_file_is_large(tracked):
    assert [str(p.relative_to(ROOT)) for p in tracked if p.is_file() and p.stat().st_size > MAX_FILE_BYTES] == []


def test_every_tracked_path_can_be_checked_out_on_windows(tracked):
    unsafe = [
        str(p.relative_to(ROOT))
        for p in tracked
        if any(WINDOWS_UNSAFE.search(part) for part in p.relative_to(ROOT).parts)
    ]
    assert unsafe == []


def test_carried_data_stays_within_its_budget(tracked):
    carried = ROOT / "benchmarks" / "carried"
    size = sum(p.stat().st_size for p in tracked if p.is_relative_to(carried) and p.is_file())
    assert size <= MAX_CARRIED_BYTES, f"benchmarks/carried holds {size / 2**20:.1f} MiB"
