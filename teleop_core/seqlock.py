"""One record in shared memory that one process writes and others read, the newest
complete one always readable (a seqlock over two slots): no reader ever waits on the
writer, nor sees half a write, not even from a writer preempted mid-write; a writer that
dies leaves a record that only goes stale. The control process's blocks
(`teleop_control.shared`) and the in-process sim's arm inbox (`sim.arm_channel`) are such.
"""

from __future__ import annotations

import threading
import time
from multiprocessing import resource_tracker, shared_memory

import numpy as np

READ_TRIES = 8  # reads of a slot rewritten under the reader before the last consistent copy is taken


class SeqBlock:
    """One record of `dtype` in shared memory, the newest complete one always readable:
    two slots, each under a seqlock, and the index of the one last completed. The writer
    fills the other slot and then flips the index (one aligned 8-byte store), so a writer
    preempted mid-write (the server's thread waiting for its interpreter) hides nothing
    from a reader but the record it has not finished. `untrack`: an attached block is left
    for its maker to remove (off for one attached in the process that made it)."""

    def __init__(self, dtype: np.dtype, name: str | None = None, untrack: bool = True):
        self.owner = name is None
        slot = 8 + -(-dtype.itemsize // 8) * 8
        self.shm = shared_memory.SharedMemory(name=name, create=name is None, size=8 + 2 * slot)
        self.name = self.shm.name
        if not self.owner and untrack:
            # The segment is the server's to remove; a child that attached must not have it
            # removed when it exits (Python's tracker would, since 3.8).
            resource_tracker.unregister(self.shm._name, "shared_memory")  # type: ignore[attr-defined]
        buf = self.shm.buf
        self._index = np.ndarray((1,), np.uint64, buf, 0)
        self._seq = [np.ndarray((1,), np.uint64, buf, 8 + k * slot) for k in (0, 1)]
        self._rec = [np.ndarray((1,), dtype, buf, 16 + k * slot) for k in (0, 1)]
        self._lock = threading.Lock()  # writers in one process take turns; the slots are for readers
        self._last: np.void | None = None  # the last consistent read
        if self.owner:
            for rec in self._rec:
                rec[0] = np.zeros((), dtype)

    def write(self, **fields) -> None:
        """Set these fields at once (a reader sees all of them or none)."""
        with self._lock:
            current = int(self._index[0])
            staged = self._rec[current].copy()
            for k, v in fields.items():
                staged[0][k] = v
            other = 1 - current
            self._seq[other][0] += 1
            self._rec[other][:] = staged
            self._seq[other][0] += 1
            self._index[0] = other

    def read(self) -> np.void:
        """A consistent copy of the newest complete record; where the writer rewrote its slot
        while it was read (it wrote twice meanwhile), tried again a few times, then the last
        consistent one. A real-time reader never spins on a writer."""
        for _ in range(READ_TRIES):
            k = int(self._index[0])
            s = int(self._seq[k][0])
            if s % 2 == 0:
                copy = self._rec[k].copy()[0]
                if int(self._seq[k][0]) == s:
                    self._last = copy
                    return copy
        if self._last is not None:
            return self._last
        time.sleep(1e-4)  # none read yet: wait for the writer (only at the very start)
        return self.read()

    def close(self) -> None:
        del self._index, self._seq, self._rec
        self.shm.close()
        if self.owner:
            self.shm.unlink()
