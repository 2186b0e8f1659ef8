"""One writer per folder: a run or an experiment folder is locked while a process writes it.

The lock is ``FOLDER/.lock``, an OS lock taken with the maintained ``filelock`` package, so a process killed
with SIGKILL lets go of it as it dies and a dead writer never blocks the next one. ``FOLDER/.lock.holder`` (JSON)
says who holds it (pid, host, since when, the command), for the one line a second writer is refused with. A
process may take the lock of a folder it already holds (a training that resumes the run it found there).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import filelock

from selfplay.errors import UsageError
from selfplay.run import write_json

LOCK_FILE = ".lock"
HOLDER_FILE = ".lock.holder"  # JSON, named so that no *.json glob of a folder picks it up
LOCK_FILES = (LOCK_FILE, HOLDER_FILE)
"""The files of a folder's lock: a folder that holds only these holds nothing."""


def holder(folder: Path) -> str:
    """Who holds ``folder``'s lock, as its holder file says (``pid N on HOST since TIME: COMMAND``).

    :param folder: a locked folder
    """
    try:
        info = json.loads((folder / HOLDER_FILE).read_text())
    except (OSError, ValueError):
        return "another process (it has not said who yet)"
    return f"pid {info['pid']} on {info['host']} since {info['since']} ({info['command']})"


@contextlib.contextmanager
def sole_writer(folder: Path, what: str) -> Iterator[None]:
    """Hold ``folder``'s lock while the block writes it; a UsageError in one line, naming the holder, when another
    process holds it. A folder the block leaves holding only the lock is removed again (as is the lock, in a folder
    that was there): refused work leaves nothing behind.

    :param folder: the folder written, made if missing
    :param what: what the folder is, for the message: ``run``, ``experiment``
    """
    made = [p for p in (folder, *folder.parents) if not p.exists()]  # the folders this call creates, innermost first
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"cannot create {folder}: {e.strerror}") from None
    lock = filelock.FileLock(str((folder / LOCK_FILE).resolve()), timeout=0, is_singleton=True)
    try:
        lock.acquire()
    except filelock.Timeout:
        raise UsageError(
            f"{folder} is being written by {holder(folder)}; one process writes a {what} at a time: wait for it "
            "to end, or stop it"
        ) from None
    outermost = lock.lock_counter == 1
    try:
        if outermost:
            since = time.strftime("%Y-%m-%d %H:%M:%S %Z")
            command = " ".join(["selfplay", *sys.argv[1:]]) if sys.argv else "python"
            write_json(
                folder / HOLDER_FILE,
                {"pid": os.getpid(), "host": socket.gethostname(), "since": since, "command": command},
            )
        yield
    finally:
        if outermost:
            (folder / HOLDER_FILE).unlink(missing_ok=True)
            if folder.is_dir() and all(p.name in LOCK_FILES for p in folder.iterdir()):
                (folder / LOCK_FILE).unlink(missing_ok=True)
                for created in made:
                    with contextlib.suppress(OSError):  # (a folder another process wrote into meanwhile stays)
                        created.rmdir()
        lock.release()
