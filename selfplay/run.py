"""Run folders: ``run.json``, atomic checkpoints, ``--init`` and ``--resume``.

::

    runs/NAME/
      run.json                      full resolved config, versions, policies, players
      checkpoints/<env_step>/       one plain SB3 zip per policy + state.json
      logs/<policy>/progress.csv    SB3 logger output (and TensorBoard events)
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import time
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any

from selfplay.atomic import write_atomic
from selfplay.errors import UsageError

RUN_FORMAT = 1
RUN_FILE = "run.json"


def package_versions() -> dict[str, str]:
    names = ("selfplay", "stable-baselines3", "torch", "gymnasium", "pettingzoo", "pymunk", "numpy")
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = version(name)
        except Exception:  # noqa: BLE001 - a missing distribution is just not recorded
            out[name] = "unknown"
    return out


def write_json(path: Path, data: dict[str, Any]) -> None:
    text = json.dumps(data, indent=2, sort_keys=False, default=str) + "\n"
    write_atomic(path, lambda tmp: Path(tmp).write_text(text))


def read_run(run_dir: Path) -> dict[str, Any]:
    """``run.json`` of ``run_dir``; a one-line UsageError if it is missing or unreadable."""
    path = Path(run_dir) / RUN_FILE
    if not path.exists():
        raise UsageError(f"{run_dir} is not a selfplay run (no {RUN_FILE})")
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise UsageError(f"{path} is corrupt: {e}") from None
    if not isinstance(data, dict) or data.get("format") != RUN_FORMAT or "policies" not in data:
        raise UsageError(f"{path} is not a selfplay run file of format {RUN_FORMAT}")
    return data


def checkpoint_steps(run_dir: Path) -> list[int]:
    """Steps of the complete checkpoints of a run (incomplete ones never get their final name)."""
    folder = Path(run_dir) / "checkpoints"
    if not folder.is_dir():
        return []
    return sorted(int(p.name) for p in folder.iterdir() if p.is_dir() and p.name.isdigit())


def checkpoint_dir(run_dir: Path, step: int) -> Path:
    return Path(run_dir) / "checkpoints" / str(step)


def write_checkpoint(run_dir: Path, step: int, files: dict[str, Any], state: dict[str, Any]) -> Path:
    """Write ``files`` (name -> callable(path)) and state.json into a temp folder, then rename it.

    The folder appears under its final name only when every file is written,
    so a killed run leaves no half checkpoint behind.
    """
    final = checkpoint_dir(run_dir, step)
    if final.exists():
        return final
    tmp = final.parent / f".tmp-{step}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        for name, write in files.items():
            write(tmp / name)
        (tmp / "state.json").write_text(json.dumps(state, indent=2) + "\n")
        for f in tmp.iterdir():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_temp(run_dir: Path) -> list[Path]:
    """Delete the ``.tmp-STEP-PID`` checkpoint folders of writers that are no longer alive."""
    folder = Path(run_dir) / "checkpoints"
    removed = []
    for tmp in sorted(folder.glob(".tmp-*-*")) if folder.is_dir() else []:
        pid = tmp.name.rpartition("-")[2]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(tmp, ignore_errors=True)
            removed.append(tmp)
    return removed


def set_aside_damaged(run_dir: Path, step: int) -> Path:
    """Rename a damaged checkpoint out of the way (kept, never deleted) so the step can be written again."""
    folder = checkpoint_dir(run_dir, step)
    target = folder.parent / f".damaged-{step}"
    n = 1
    while target.exists():
        n += 1
        target = folder.parent / f".damaged-{step}-{n}"
    os.replace(folder, target)
    return target


@dataclass(frozen=True)
class RunRef:
    """``RUN`` or ``RUN@STEP`` from the command line."""

    run_dir: Path
    step: int | None

    @classmethod
    def parse(cls, text: str) -> RunRef:
        path, sep, step = text.rpartition("@") if "@" in text else (text, "", "")
        if sep and not step.isdigit():
            raise UsageError(f"bad checkpoint reference {text!r}: use RUN or RUN@STEP")
        return cls(Path(path), int(step) if sep else None)

    def resolve(self) -> tuple[dict[str, Any], int]:
        """(run.json, checkpoint step) after checking the run and the step exist."""
        info = read_run(self.run_dir)
        steps = checkpoint_steps(self.run_dir)
        if not steps:
            raise UsageError(f"{self.run_dir} has no checkpoints")
        if self.step is None:
            return info, steps[-1]
        if self.step not in steps:
            raise UsageError(f"{self.run_dir} has no checkpoint at step {self.step}; it has {steps}")
        return info, self.step


def new_run_record(cfg_dict: dict, env_id: str, paradigm: dict, policies: dict, players: dict, init: dict | None) -> dict:
    return {
        "format": RUN_FORMAT,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "versions": package_versions(),
        "env": cfg_dict["env"],
        "env_id": env_id,
        "paradigm": cfg_dict["paradigm"],
        "config": cfg_dict,
        "schedule": paradigm,
        "policies": policies,
        "players": players,
        "init": init,
        "status": "running",
        "checkpoints": [],
    }
