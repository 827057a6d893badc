"""The mission timeline: every transition of authority, and every notable event, with
its time and reason, appended to a JSON-lines file and flushed to disk at once, so a
crash loses nothing."""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path


class Timeline:
    """The mission timeline: JSON lines, each flushed and synced as it is written."""

    def __init__(self, path: Path | None = None):
        self.path = Path(path) if path else None
        self.entries: list[dict] = []
        self._lock = threading.Lock()
        self._file = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a", encoding="utf-8")

    def add(self, kind: str, **fields) -> dict:
        entry = {"time": time.time(), "kind": kind, **fields}
        line = json.dumps(entry, default=_plain, sort_keys=True)
        with self._lock:
            self.entries.append(json.loads(line))
            if self._file is not None:
                self._file.write(line + "\n")
                self._file.flush()
                os.fsync(self._file.fileno())
        return entry

    @staticmethod
    def load(path: Path) -> list[dict]:
        """Every complete entry in a timeline file (a torn last line is skipped)."""
        out = []
        for line in Path(path).read_text(encoding="utf-8").splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return out

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None


def _plain(x):
    if hasattr(x, "to_dict"):
        return x.to_dict()
    if hasattr(x, "tolist"):
        return x.tolist()
    if hasattr(x, "__dict__"):
        return x.__dict__
    return str(x)
