"""Stop a child process once the process that started it is gone.

A server or sim left running after the benchmark or rehearsal that started it was killed
takes a core from whatever runs next (and on a robot's laptop keeps its camera and serial
port open). Its parent cannot clean up after a SIGKILL, so the child watches for itself.
"""

from __future__ import annotations

import ctypes
import os
import signal
import threading
from collections.abc import Callable

PR_SET_PDEATHSIG = 1


def watch_parent(on_gone: Callable[[], None], period: float = 0.5, parent: int | None = None) -> threading.Thread:
    """Call `on_gone` once, from a daemon thread, when this process's parent has exited
    (it is re-parented then, so its parent id changes). `parent`: the pid the starter
    had, for a child that may be re-parented before it gets here."""
    parent = os.getppid() if parent is None else parent

    def watch() -> None:
        stop = threading.Event()
        while not stop.wait(period):
            if os.getppid() != parent:
                on_gone()
                return

    t = threading.Thread(target=watch, name="parent-watch", daemon=True)
    t.start()
    return t


def signal_with_parent(sig: int = signal.SIGTERM) -> Callable[[], None]:
    """A `preexec_fn` for a child that is not ours to change (coturn): the kernel sends it
    `sig` when the thread that started it ends, so start it from a thread that lasts."""

    def preexec() -> None:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(sig))

    return preexec
