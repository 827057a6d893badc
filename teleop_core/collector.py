"""The garbage collector kept off the robot's time.

A full pass of CPython's collector walks every tracked object with the interpreter
held, so the network and control threads wait for it. What the server builds at its
start (modules, the robot's model, the app) lives as long as the process: frozen, it
is no longer walked, and a full pass costs only what was made since (measured in the
server while an S-graph system streamed a building in: 101 ms a pass -> 17 ms).
"""

from __future__ import annotations

import gc


def settle() -> int:
    """Collect what start-up left behind, then freeze the rest; the objects frozen."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
