"""The screens' view of a graph and the numbered diffs that made it.

A screen that last looked at revision r gets what changed since (the diffs after r,
merged), not the whole view; one further behind than the log keeps gets None and
diffs its own copy against the view. The view is replaced by each change, never
changed in place, so a reader on another thread always holds a whole one.
"""

from __future__ import annotations

import collections
import threading

from sgraph_link import graph_view

LOG = 512  # diffs kept for screens that fall behind


class ViewLog:
    """The screens' view of an external graph and the diffs that led to it, so that a
    screen that fell behind catches up from its revision instead of reloading the whole."""

    def __init__(self, keep: int = LOG) -> None:
        self._lock = threading.Lock()
        self.view: tuple[dict, dict] = ({}, {})
        self.revision = 0
        self._log: collections.deque[tuple[int, dict]] = collections.deque(maxlen=keep)

    def record(self, view: tuple[dict, dict], diff: dict | None) -> None:
        """`view` is now what screens draw; `diff` is what turned the last one into it."""
        with self._lock:
            self.view = view
            if diff is not None:
                self.revision += 1
                self._log.append((self.revision, diff))

    def advance(self, diff: dict | None) -> None:
        """A diff made elsewhere (the store's worker) applied to this copy of the view."""
        if diff is not None:
            self.record(graph_view.apply(self.view, diff), diff)

    def since(self, revision: int) -> tuple[int, dict | None, tuple[dict, dict]]:
        """(the newest revision, what changed after `revision` or None, the view now)."""
        with self._lock:
            rev, view, log = self.revision, self.view, list(self._log)
        if revision >= rev or not log or log[0][0] > revision + 1:
            return rev, None, view
        merged = None
        for r, change in log:
            if r > revision:
                merged = change if merged is None else graph_view.merge(merged, change)
        return rev, merged, view
