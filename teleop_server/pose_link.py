"""The server's side of the pose link (`--pose-link`, with `--control-process`).

A page may send its hand samples on a peer connection of their own to a process of its
own (`pose_link_child`), which writes each one into the control process's shared memory
as it comes, so that a sample's way to the arm never waits for the server's interpreter
(its video's threads). The server signals that peer (`answer`: the page's offer, through
its own authenticated session), closes it with the session, and reads back every message
the link brought (`linked_pose`), with when it came and whether the arm has it: its
records, heartbeat and base input see those messages as the session's own. The link
process is started with the server; one that dies is started again for the next page's
offer, its pages told, back on the session's own pose channel meanwhile.
"""

from __future__ import annotations

import asyncio
import base64
import dataclasses
import itertools
import json
import logging
import os
import pickle
import subprocess
import sys
from collections.abc import Mapping
from typing import Protocol

from teleop_control.process_arm import ProcessArm
from teleop_server.config import ServerConfig
from teleop_server.pose_link_child import LinkArgs

log = logging.getLogger(__name__)

ANSWER_TIMEOUT = 10.0  # s for the link's answer to a page's offer
READY_TIMEOUT = 30.0  # s for a new link process to come up (it imports aiortc)


@dataclasses.dataclass(frozen=True)
class LinkedPose:
    """A message a page's pose link brought, as the link saw it."""

    session: str
    raw: str
    arrival: float  # wall
    arrival_mono: float
    seq: int  # in the control process's link block, 0: not written there
    written: float  # wall, once written


class LinkedSession(Protocol):
    """What the link hands a page's session: the messages its link brought, and why one was refused."""

    def linked_pose(self, pose: LinkedPose) -> None: ...
    def link_refused(self, reason: str) -> None: ...
    def link_closed(self) -> None: ...


class PoseLink:
    """The pose link process, started with the server and again, after it died, for the next offer."""

    def __init__(self, arm: ProcessArm, config: ServerConfig, sessions: Mapping[str, LinkedSession]):
        c = config.control
        level = None if c.realtime_priority is None else max(1, c.realtime_priority - 1)  # below the arm's process
        self.args = LinkArgs(
            names=arm.blocks.names,
            dof=arm.config.arm.dof,
            ice=config.ice,
            loopback_ice=config.loopback_ice,
            max_lateness=c.max_sample_lateness,
            realtime_priority=level,
            max_links=config.max_sessions,
        )
        self.wake = arm.link_wake
        self.sessions = sessions
        self.process: subprocess.Popen | None = None
        self._ids = itertools.count(1)
        self._waiting: dict[int, asyncio.Future] = {}
        self._ready: asyncio.Future | None = None
        self._buffer = b""
        self.linked: set[str] = set()  # the sessions with a link open
        self.starts = 0

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    async def start(self) -> None:
        """Up before the first page asks (its start imports aiortc); a failure is said, and
        the first offer tries again."""
        try:
            await self._running()
        except Exception as e:
            log.error("the pose link did not start: %s: %s", type(e).__name__, e)

    async def answer(self, session: str, sdp: str) -> str:
        """The link's SDP answer to a page's offer for `session`."""
        await self._running()
        n = next(self._ids)
        fut = self._waiting[n] = asyncio.get_running_loop().create_future()
        self._send({"op": "offer", "id": n, "session": session, "sdp": sdp})
        try:
            answer = await asyncio.wait_for(fut, ANSWER_TIMEOUT)
        finally:
            self._waiting.pop(n, None)
        self.linked.add(session)
        return answer

    def close_session(self, session: str) -> None:
        if self.process is not None and self.process.poll() is None:
            self._send({"op": "close", "session": session})

    def close(self) -> None:
        p, self.process = self.process, None
        if p is None:
            return
        asyncio.get_event_loop().remove_reader(p.stdout.fileno())  # type: ignore[union-attr]
        p.stdin.close()  # type: ignore[union-attr]
        try:
            p.wait(timeout=3)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=3)
        p.stdout.close()  # type: ignore[union-attr]

    # -- the process -------------------------------------------------------------------
    async def _running(self) -> None:
        if self.process is not None and self.process.poll() is None:
            if self._ready is not None:
                await asyncio.wait_for(asyncio.shield(self._ready), READY_TIMEOUT)
            return
        if self.process is not None:
            log.error("the pose link exited (code %s): starting it again", self.process.returncode)
            self.close()
        loop = asyncio.get_running_loop()
        self._ready = loop.create_future()
        self._buffer = b""
        self.process = subprocess.Popen(
            [sys.executable, "-m", "teleop_server.pose_link_child", str(self.wake)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            pass_fds=(self.wake,),
        )
        self.starts += 1
        assert self.process.stdin is not None and self.process.stdout is not None
        os.set_blocking(self.process.stdout.fileno(), False)
        loop.add_reader(self.process.stdout.fileno(), self._readable)
        self._send_line(base64.b64encode(pickle.dumps(self.args)))
        log.info("pose link %d started", self.process.pid)
        await asyncio.wait_for(asyncio.shield(self._ready), READY_TIMEOUT)

    def _send(self, item: dict) -> None:
        self._send_line(json.dumps(item).encode())

    def _send_line(self, line: bytes) -> None:
        p = self.process
        if p is None or p.stdin is None:
            return
        try:
            p.stdin.write(line + b"\n")
            p.stdin.flush()
        except (BrokenPipeError, OSError) as e:
            log.error("the pose link is gone: %s", e)

    def _readable(self) -> None:
        p = self.process
        if p is None or p.stdout is None:
            return
        try:
            data = os.read(p.stdout.fileno(), 1 << 16)
        except BlockingIOError:
            return
        if (
            not data
        ):  # its end: gone; its pages are told (theirs is the session's own channel), the next offer starts another
            asyncio.get_event_loop().remove_reader(p.stdout.fileno())
            for fut in self._waiting.values():
                if not fut.done():
                    fut.set_exception(RuntimeError("the pose link exited"))
            for sid in list(self.linked):
                self._closed(sid)
            return
        *lines, self._buffer = (self._buffer + data).split(b"\n")
        for line in lines:
            try:
                self._said(json.loads(line))
            except Exception:
                log.exception("pose link: a message not understood")

    def _closed(self, sid: str) -> None:
        self.linked.discard(sid)
        session = self.sessions.get(sid)
        if session is not None:
            session.link_closed()

    def _said(self, item: dict) -> None:
        op = item.get("op")
        session = self.sessions.get(str(item.get("session")))
        if op == "pose" and session is not None:
            session.linked_pose(
                LinkedPose(
                    str(item["session"]),
                    str(item["raw"]),
                    float(item["arrival"]),
                    float(item["mono"]),
                    int(item["seq"]),
                    float(item["written"]),
                )
            )
        elif op in ("answer", "error"):
            fut = self._waiting.get(int(item.get("id") or 0))
            if fut is not None and not fut.done():
                if op == "answer":
                    fut.set_result(str(item["sdp"]))
                else:
                    fut.set_exception(ValueError(str(item.get("error"))))
        elif op == "rejected":
            if session is not None:
                session.link_refused(str(item.get("reason")))
        elif op == "closed":
            self._closed(str(item.get("session")))
        elif op == "ready" and self._ready is not None and not self._ready.done():
            self._ready.set_result(None)
