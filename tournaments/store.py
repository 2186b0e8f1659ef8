"""The match table: one JSON line per game, appended and fsynced as games finish.

It is the single source of truth: ratings and tables are pure functions of
``MatchTable.frame()``. A run killed mid-write leaves at most a torn last
line, which is dropped on the next open, so no game is lost or counted twice.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pandas as pd


class MatchTable:
    def __init__(self, path: Path):
        self.path = Path(path)
        self.rows: list[dict[str, Any]] = []
        if self.path.exists():
            self._load()

    def _load(self) -> None:
        data = self.path.read_bytes()
        good = data[: data.rfind(b"\n") + 1]  # a torn last line (killed mid-write) is dropped
        if len(good) != len(data):
            with open(self.path, "r+b") as f:
                f.truncate(len(good))
        for line in good.decode().splitlines():
            if line.strip():
                self.rows.append(json.loads(line))

    def keys(self) -> set[str]:
        return {r["game"] for r in self.rows}

    def append(self, row: dict[str, Any]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(json.dumps(row) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.rows.append(row)

    def frame(self) -> pd.DataFrame:
        return pd.DataFrame(self.rows)
