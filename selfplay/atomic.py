"""Write files and folders so a reader never sees half of one: build a temp sibling, then rename it."""

from __future__ import annotations

import io
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch


def write_atomic(path: str | os.PathLike, write: Callable[[str], object]) -> Path:
    """Call ``write(tmp_path)`` then rename ``tmp_path`` onto ``path`` (``os.replace`` is atomic).

    :param path: the file to write; missing parent folders are made
    :param write: writes the whole file at the path (a ``str``) it is given: a temp file beside ``path`` that keeps
        ``path``'s suffix, so writers that pick a format from it work. If it raises, the temp file is removed and
        ``path`` stays as it was
    :return: ``path``, as a :class:`~pathlib.Path`
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual permissions
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_folder_atomic(path: str | os.PathLike, fill: Callable[[Path], None], replace: bool = False) -> Path:
    """Call ``fill(tmp_folder)``, fsync what it wrote, then rename the folder onto ``path``.

    :param path: the folder to make
    :param fill: writes the folder's files into the temp folder (a :class:`~pathlib.Path`) it is given:
        ``.tmp-NAME-PID`` beside ``path``, so a dead writer's is recognisable by its PID. If it raises, the temp
        folder is removed
    :param replace: replace an existing ``path``; the old folder goes only once the new one is in place. False keeps
        an existing ``path`` as it is, without calling ``fill``
    :return: ``path``, as a :class:`~pathlib.Path`
    """
    path = Path(path)
    if path.exists() and not replace:
        return path
    tmp = path.parent / f".tmp-{path.name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        fill(tmp)
        for f in (f for f in tmp.rglob("*") if f.is_file()):
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        old = path.parent / f".old-{path.name}-{os.getpid()}"
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def write_arrays(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> None:
    """``arrays`` as a compressed ``.npz`` at ``path``, atomically and without pickles (a checkpoint's rollouts
    and imitation dataset; a pixel policy's rollout holds stacked frames, which compress many times over).

    :param path: the file to write, its name as given (no ``.npz`` is added)
    :param arrays: name -> array; names may hold ``/`` (``role/obs``); object arrays are refused (ValueError)
    """
    buffer = io.BytesIO()
    np.savez_compressed(buffer, allow_pickle=False, **arrays)
    write_atomic(path, lambda tmp: Path(tmp).write_bytes(buffer.getvalue()))


def write_tensors(path: str | os.PathLike, obj: object) -> None:
    """``torch.save(obj)`` at ``path``, atomically; the bytes depend only on ``obj`` (a pool snapshot, a league
    player's starting weights). ``torch.save`` to a file name records the name's stem in the archive, which would
    be the temp file's random one.

    :param path: the file to write
    :param obj: tensors, or dicts of them
    """
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    write_atomic(path, lambda tmp: Path(tmp).write_bytes(buffer.getvalue()))


def read_arrays(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` :func:`write_arrays` wrote; raises if the file is damaged.

    :param path: the ``.npz`` file
    :return: name -> array, all read into memory
    """
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}
