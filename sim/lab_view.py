"""The lab seen from outside the robot: ground truth for a rehearsal's scripted operator.

A person in the headset judges a grasp by eye; the scripted operator reads where the
bottle, the tool and the tables really are instead, and the rehearsal stands the sim's
perception in for the Situational-Graph system's. With the sim in the same process that
is the `SimRobot` itself (`LocalLabView`); with the sim behind its Spot API in its own
process, as a real robot is, the same questions go over a Unix socket in the caller's
private folder (`LabViewServer` there, `RemoteLabView` here), as a motion-capture system
in a test lab would answer them. Observation only: nothing here commands the robot, except
placing an object before the mission starts.
"""

from __future__ import annotations

import logging
import secrets
import threading
from multiprocessing.connection import Client, Listener
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

#: What a remote caller may ask; nothing else is run.
QUESTIONS = ("body_position", "body_axes", "tool_position", "table_tops", "state", "perceive", "place_object")


class LocalLabView:
    """The lab's ground truth from a `SimRobot` in this process."""

    def __init__(self, robot):
        self.robot = robot

    def body_position(self, name: str) -> np.ndarray:
        return self.robot.body_position(name)

    def body_axes(self, name: str) -> np.ndarray:
        """A body's rotation in the world (columns: its x, y, z axes)."""
        with self.robot.lock:
            return self.robot.data.body(name).xmat.reshape(3, 3).copy()

    def tool_position(self) -> np.ndarray:
        return self.robot.tool_position()

    def table_tops(self) -> list[tuple[float, float, float, float]]:
        """Centre and half sizes (cx, cy, hx, hy) of every table top in the lab."""
        m, d = self.robot.model, self.robot.data
        with self.robot.lock:
            return [
                (float(d.geom_xpos[k][0]), float(d.geom_xpos[k][1]), float(m.geom_size[k][0]), float(m.geom_size[k][1]))
                for k in range(m.ngeom)
                if m.geom(k).name.endswith("_top")
            ]

    def state(self):
        return self.robot.state()

    def perceive(self):
        return self.robot.perceive()

    def place_object(self, name: str, position) -> None:
        self.robot.place_object(name, position)


def key_path(socket_path: Path) -> Path:
    return Path(str(socket_path) + ".key")


class LabViewServer:
    """Answers `RemoteLabView` on a Unix socket; the key that admits a caller sits beside
    it in a file only this user can read."""

    def __init__(self, robot, socket_path: Path):
        self.view = LocalLabView(robot)
        self.path = Path(socket_path)
        key = secrets.token_bytes(32)
        kp = key_path(self.path)
        kp.unlink(missing_ok=True)
        kp.touch(mode=0o600)
        kp.write_bytes(key)
        self.path.unlink(missing_ok=True)
        self._listener = Listener(str(self.path), family="AF_UNIX", authkey=key)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, name="lab-view", daemon=True)

    def start(self) -> LabViewServer:
        self._thread.start()
        return self

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn = self._listener.accept()
            except Exception:
                if self._stop.is_set():
                    return
                log.warning("lab view: a caller was refused (wrong key?)")
                continue
            threading.Thread(target=self._serve, args=(conn,), name="lab-view-caller", daemon=True).start()

    def _serve(self, conn) -> None:
        with conn:
            while not self._stop.is_set():
                try:
                    question, args = conn.recv()
                except (EOFError, OSError):
                    return
                try:
                    if question not in QUESTIONS:
                        raise ValueError(f"the lab view does not answer {question!r}")
                    conn.send(("ok", getattr(self.view, question)(*args)))
                except Exception as e:  # the caller sees the error; the view goes on
                    conn.send(("error", f"{type(e).__name__}: {e}"))

    def close(self) -> None:
        self._stop.set()
        self._listener.close()
        self.path.unlink(missing_ok=True)
        key_path(self.path).unlink(missing_ok=True)


class RemoteLabView:
    """The lab's ground truth from a sim in another process (`teleop sim spot-api --lab-view`)."""

    def __init__(self, socket_path: Path):
        self._conn = Client(str(socket_path), family="AF_UNIX", authkey=key_path(Path(socket_path)).read_bytes())
        self._lock = threading.Lock()

    def _ask(self, question: str, *args):
        with self._lock:
            self._conn.send((question, args))
            status, answer = self._conn.recv()
        if status != "ok":
            raise RuntimeError(f"lab view: {answer}")
        return answer

    def body_position(self, name: str) -> np.ndarray:
        return self._ask("body_position", name)

    def body_axes(self, name: str) -> np.ndarray:
        return self._ask("body_axes", name)

    def tool_position(self) -> np.ndarray:
        return self._ask("tool_position")

    def table_tops(self) -> list[tuple[float, float, float, float]]:
        return self._ask("table_tops")

    def state(self):
        return self._ask("state")

    def perceive(self):
        return self._ask("perceive")

    def place_object(self, name: str, position) -> None:
        self._ask("place_object", name, [float(v) for v in position])

    def close(self) -> None:
        self._conn.close()
