"""One writer per folder: a second process is refused in one line naming the first; a killed one never blocks."""

import os
import signal
import subprocess
import sys

import pytest

from selfplay.commands.cli import main
from selfplay.errors import UsageError
from selfplay.locks import HOLDER_FILE, LOCK_FILE, LOCK_FILES, sole_writer

HOLD = "import sys, time\nfrom pathlib import Path\nfrom selfplay.locks import sole_writer\n" + (
    "with sole_writer(Path(sys.argv[1]), 'run'):\n    print('held', flush=True)\n    time.sleep(60)\n"
)


def _holding(folder):
    """A process holding ``folder``'s lock, once it says so."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


def test_a_second_writer_is_refused_naming_the_first_and_a_killed_one_never_blocks(tmp_path):
    folder = tmp_path / "run"
    proc = _holding(folder)
    try:
        with (
            pytest.raises(UsageError, match=rf"is being written by pid {proc.pid} on .* since "),
            sole_writer(folder, "run"),
        ):
            pass
    finally:
        os.kill(proc.pid, signal.SIGKILL)  # no chance to let go of the lock or remove its holder file
        proc.wait()
    assert (folder / HOLDER_FILE).exists()
    with sole_writer(folder, "run"), sole_writer(folder, "run"):  # free again; and this process may nest
        assert f'"pid": {os.getpid()}' in (folder / HOLDER_FILE).read_text()
    assert list(folder.iterdir()) == []  # it held nothing but the lock: the lock goes too


def test_refused_work_leaves_no_folder_behind(tmp_path):
    with pytest.raises(UsageError, match="refused"), sole_writer(tmp_path / "new" / "run", "run"):
        raise UsageError("refused")  # as a training does when its models refuse, before it writes anything
    assert list(tmp_path.iterdir()) == []  # the folders the lock made are gone, parents included


def test_two_resumes_of_one_run_at_once_refuse_the_second_in_one_line(tmp_path, tiny, capsys):
    run = tmp_path / "run"
    assert main(["train", "--timesteps", "64", "--checkpoints", "32", "--out", str(run), "--no-progress", *tiny]) == 0
    files = lambda: sorted(p.relative_to(run) for p in run.rglob("*") if p.name not in LOCK_FILES)  # noqa: E731
    before = files()
    proc = _holding(run)
    try:
        assert main(["train", "--resume", str(run), "--no-progress"]) == 2
        assert main(["train", "--timesteps", "64", "--checkpoints", "32", "--out", str(run), *tiny]) == 2
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(f"is being written by pid {proc.pid}" in line for line in err)
    assert files() == before  # nothing written by the refused ones
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0  # the killed holder does not block
    assert (run / LOCK_FILE).exists()
