"""Logs that repeat at a loop's rate say so once, then again every few seconds with a
count: a failing 500 Hz loop must not write 500 tracebacks a second."""

from __future__ import annotations

import logging
import threading
import time


class RateLimitedLog:
    """At most one record per key every `period` seconds; the next says how many were held back."""

    def __init__(self, logger: logging.Logger, period: float = 5.0):
        self.logger = logger
        self.period = period
        self._lock = threading.Lock()
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def _due(self, key: str) -> int | None:
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(key, -float("inf")) < self.period:
                self._held[key] = self._held.get(key, 0) + 1
                return None
            self._last[key] = now
            return self._held.pop(key, 0)

    def exception(self, key: str, msg: str, *args) -> bool:
        """Log with the traceback when due; returns whether it was written."""
        return self._log(logging.ERROR, key, msg, args, exc_info=True)

    def warning(self, key: str, msg: str, *args) -> bool:
        return self._log(logging.WARNING, key, msg, args)

    def error(self, key: str, msg: str, *args) -> bool:
        return self._log(logging.ERROR, key, msg, args)

    def _log(self, level: int, key: str, msg: str, args: tuple, exc_info: bool = False) -> bool:
        held = self._due(key)
        if held is None:
            return False
        suffix = f" ({held} more like it since the last report)" if held else ""
        self.logger.log(level, msg + suffix, *args, exc_info=exc_info)
        return True
