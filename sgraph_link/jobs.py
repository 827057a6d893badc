"""Jobs chosen on a console for an external S-graph system: sent as events it reads,
answered by it, both in the timeline.

With the built-in autonomy a click on the map picks the job directly. An external
system plans for itself, so here the choice is an offer it reads from the API
(`GET /api/sgraph/jobs`) and answers (`POST /api/sgraph/jobs/{id}/answer`): accepted
with its plan, or refused with its reason. Nothing waits on the answer.
"""

from __future__ import annotations

import collections
import itertools
import threading

from sgraph_link.timeline import Timeline

KEPT = 1000  # job choices remembered for readers that fall behind


class JobBoard:
    """Job choices for the external system, each with its answer once it gives one."""

    def __init__(self, timeline: Timeline, listener=None):
        self.timeline = timeline
        self.listener = listener  # called with each job as it is chosen and as it is answered
        self._lock = threading.Lock()
        self._jobs: collections.OrderedDict[int, dict] = collections.OrderedDict()
        self._ids = itertools.count(1)
        self.changed = threading.Condition(self._lock)

    def choose(self, target: str, level: int, by: str, now: float, behavior: str | None = None) -> dict:
        with self._lock:
            job = {
                "id": next(self._ids),
                "target": target,
                "behavior": behavior,
                "level": level,
                "by": by,
                "time": now,
                "answer": None,
            }
            self._jobs[job["id"]] = job
            while len(self._jobs) > KEPT:
                self._jobs.popitem(last=False)
            self.changed.notify_all()
        self.timeline.add("job_sent", target=target, behavior=behavior, level=level, by=by, job=job["id"])
        if self.listener is not None:
            self.listener(dict(job))
        return dict(job)

    def answer(self, job_id: int, accepted: bool, reason: str, now: float) -> dict:
        with self._lock:
            job = self._jobs.get(job_id)
            if job is None:
                raise KeyError(f"no job {job_id}")
            if job["answer"] is not None:
                raise ValueError(f"job {job_id} was answered already")
            job["answer"] = {"accepted": bool(accepted), "reason": reason[:200], "time": now}
            self.changed.notify_all()
            out = dict(job)
        self.timeline.add(
            "job_answered", job=job_id, target=out["target"], accepted=bool(accepted), reason=reason[:200]
        )
        if self.listener is not None:
            self.listener(out)
        return out

    def since(self, first: int) -> list[dict]:
        """Jobs with an id from `first` on, answered or not, oldest first."""
        with self._lock:
            return [dict(j) for i, j in self._jobs.items() if i >= first]

    def newest(self) -> int:
        with self._lock:
            return next(reversed(self._jobs), 0)
