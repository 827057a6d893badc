"""The mission timeline: every transition of authority, and every notable event, with
its time and reason, appended to a JSON-lines file and flushed to disk at once, so a
crash loses nothing.

Writing it is best-effort behind the authority: a disk that fills or fails stops the
file (with the reason in `error`, which every page is shown), never a transition; the
file also stops, saying so, before the disk is full."""

from __future__ import annotations

import collections
import json
import logging
import os
import shutil
import threading
import time
from pathlib import Path

KEEP_IN_MEMORY = 10_000  # newest entries served by the API; the file keeps them all
MAX_FILE_BYTES = 16 * 1024 * 1024  # then the file rotates to .1, .2, .3
ROTATED_FILES = 3
MIN_FREE_BYTES = 64 * 1024 * 1024  # the file stops before its disk has less than this

log = logging.getLogger(__name__)


class Timeline:
    """The mission timeline: JSON lines, each flushed and synced as it is written.

    Memory is bounded (the newest KEEP_IN_MEMORY entries, numbered from the first ever
    written) and so is the disk (rotation by size)."""

    def __init__(self, path: Path | None = None, keep: int = KEEP_IN_MEMORY, max_bytes: int = MAX_FILE_BYTES):
        self.path = Path(path) if path else None
        self.max_bytes = max_bytes
        self._entries: collections.deque[dict] = collections.deque(maxlen=keep)
        self._count = 0  # entries ever added; the oldest kept is number count - len
        self._lock = threading.Lock()
        self._file = None
        self.error: str | None = None  # why the file stopped; the entries go on in memory
        self.min_free = MIN_FREE_BYTES
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a", encoding="utf-8")

    @property
    def entries(self) -> list[dict]:
        """The entries kept in memory, oldest first (a copy)."""
        with self._lock:
            return list(self._entries)

    @property
    def count(self) -> int:
        return self._count

    def page(self, since: int, limit: int) -> tuple[int, list[dict]]:
        """(number of the first entry returned, up to `limit` entries from number `since`)."""
        with self._lock:
            first_kept = self._count - len(self._entries)
            start = max(since, first_kept)
            offset = start - first_kept
            return start, [self._entries[i] for i in range(offset, min(len(self._entries), offset + limit))]

    def add(self, kind: str, **fields) -> dict:
        entry = {"time": time.time(), "kind": kind, **fields}
        line = json.dumps(entry, default=_plain, sort_keys=True)
        with self._lock:
            self._entries.append(json.loads(line))
            self._count += 1
            if self._file is not None and self.error is None:
                try:
                    self._write(line)
                except OSError as e:
                    self._stop_writing(f"the timeline stopped writing {self.path}: {e.strerror or e}")
        return entry

    def _write(self, line: str) -> None:
        free = shutil.disk_usage(self.path.parent).free
        if free < self.min_free:
            self._stop_writing(
                f"the timeline stopped writing {self.path}: {free // 2**20} MB left on its disk "
                f"(it stops below {self.min_free // 2**20} MB)"
            )
            return
        self._file.write(line + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        if self._file.tell() > self.max_bytes:
            self._rotate()

    def _stop_writing(self, why: str) -> None:
        self.error = why
        log.error("%s; the mission goes on, its timeline in memory only", why)
        try:
            self._file.close()
        except OSError:
            pass
        self._file = None

    def _rotate(self) -> None:
        """path -> path.1 -> path.2 ...; the oldest beyond ROTATED_FILES goes."""
        self._file.close()
        for i in range(ROTATED_FILES - 1, 0, -1):
            older = self.path.with_name(f"{self.path.name}.{i}")
            if older.exists():
                older.replace(self.path.with_name(f"{self.path.name}.{i + 1}"))
        self.path.replace(self.path.with_name(f"{self.path.name}.1"))
        self._file = open(self.path, "a", encoding="utf-8")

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
