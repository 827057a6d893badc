"""The operator console's server side: live supervision pushed to desktop pages.

A supervisor watches the autonomy work before anyone puts on the headset: the graph as
it grows on the lab's map, what the autonomy intends and why, who commands, its
requests with a picture, the timeline, one eye as a flat picture and each link's
health. `ConsoleHub` gathers all of that ten times a second off the event loop and
pushes only what changed (the graph as diffs, the map when it changed) to every
console as server-sent events; a console that falls behind is dropped and, on
reconnecting, gets a fresh full picture. Commands come back as HTTP requests, each
stamped with who sent it; the observer credential may stop the robot (anyone may) and
reset its own stop, nothing else.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import logging
import math
import secrets
import threading
import time
import zlib
from collections import OrderedDict, deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from sgraph_link import graph_view
from teleop_server.estop import ResetRefused
from teleop_server.flat_view import FlatView, jpeg, left_eye
from teleop_server.hosts import ConsoleHost
from teleop_server.messages import json_safe

log = logging.getLogger(__name__)

PERIOD = 0.1  # s between gatherings
GRAPH_BUDGET = 0.15  # of one core: the graph's diff runs as often as this allows, every gathering at most ...
GRAPH_MAX_SKIP = 3  # ... and at least every third
MAP_EVERY = 10  # gatherings between map checks (1 Hz)
LINKS_EVERY = 10
QUEUE = 50  # updates a console may fall behind before it is dropped (5 s)
MAX_ISSUED = 4096  # console ids remembered (the oldest forgotten first)
TIMELINE_ON_CONNECT = 300
PATH_STEP = 0.1  # m between the path's points
PATH_POINTS = 4000
PICTURES = 16  # request pictures kept for consoles that connect later
VIDEO_FPS = 5.0

OBSERVER = "observer"
#: What the observer credential may send: a stop is everyone's right, and its own reset.
OBSERVER_MAY = ("estop", "reset")
COMMANDS = ("estop", "reset", "take_over", "release", "select_job", "select_behavior", "answer")


class CommandRefused(Exception):
    """A console command that the authority or the credential does not allow; says why."""

    def __init__(self, message: str, status: int = 409):
        super().__init__(message)
        self.status = status


@dataclass(eq=False)  # each is its own: kept in a set
class Subscriber:
    """One console's stream: a bounded queue of encoded updates."""

    role: str
    console: str = ""  # the id the server issued it: its stops are its own
    queue: asyncio.Queue = field(default_factory=lambda: asyncio.Queue(QUEUE))


def map_picture(grid) -> dict:
    """The occupancy grid as a PNG (unknown grey, free light, occupied dark), top row the
    highest y, with where it lies in the world."""
    cells = np.flipud(grid.cells)
    img = np.full(cells.shape, 70, np.uint8)
    img[cells == 0] = 235
    img[cells > 0] = 20
    ok, png = cv2.imencode(".png", img)
    return {
        "png": base64.b64encode(png.tobytes()).decode(),
        "x0": grid.x0,
        "y0": grid.y0,
        "resolution": grid.resolution,
        "width": int(cells.shape[1]),
        "height": int(cells.shape[0]),
    }


class ConsoleHub:
    """Gathers the supervision picture off the event loop and pushes what changed to each console."""

    def __init__(self, runtime: ConsoleHost):
        self.runtime = runtime
        self.subscribers: set[Subscriber] = set()
        self.issued: OrderedDict[str, str] = OrderedDict()  # console id -> the credential it was issued to
        self.closed = threading.Event()
        self._task: asyncio.Task | None = None
        self._view: tuple[dict, dict] = ({}, {})
        self._map: dict | None = None
        self._map_crc: int | None = None
        self._path: list[list[float]] = []
        self._timeline_next = 0
        self._last: dict = {}  # the last authority, intent, links and estop sent
        self._pictures: dict[int, str] = {}
        self._flat: FlatView | None = None
        self._flat_jpeg: tuple[int, bytes] | None = None
        self._flat_lock = threading.Lock()
        self._ticks = 0
        self._graph_rev = 0  # the external graph's revision this hub's view is at
        self._graph_due = 0  # the gathering at which the graph is diffed next
        self._graph_cost = 0.0  # s a diff usually takes (smoothed)
        self.gather_ms: deque[float] = deque(maxlen=1000)  # how long each gathering took

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> None:
        self._task = asyncio.ensure_future(self._run())

    def close(self) -> None:
        """Ends every console's stream (before the server shuts down, so none holds it open)."""
        self.closed.set()
        for sub in list(self.subscribers):
            with contextlib.suppress(asyncio.QueueFull, asyncio.QueueEmpty):
                sub.queue.put_nowait(None)
        if self._task is not None:
            self._task.cancel()

    # -- subscribers -----------------------------------------------------------------
    def issue(self, role: str, asked: str | None = None) -> str:
        """The console id for a stream: the one it had (a reconnect) if the server issued it
        to this credential, else a new one. A client cannot choose one: a copied or guessed
        id does not reset another console's stop."""
        if asked and self.issued.get(asked) == role:
            self.issued.move_to_end(asked)
            return asked
        console = "c" + secrets.token_urlsafe(12)
        self.issued[console] = role
        while len(self.issued) > MAX_ISSUED:
            self.issued.popitem(last=False)
        return console

    async def subscribe(self, role: str, asked: str | None = None) -> tuple[Subscriber, str]:
        """A new console: its stream, and the full picture it starts from (encoded), with
        the console id the server issued it."""
        sub = Subscriber(role, self.issue(role, asked))
        first = await asyncio.to_thread(self._encode, self._full(role) | {"console_id": sub.console})
        self.subscribers.add(sub)
        return sub, first

    def unsubscribe(self, sub: Subscriber) -> None:
        self.subscribers.discard(sub)

    def _full(self, role: str) -> dict:
        rt = self.runtime
        tl = rt.authority.handover.timeline if rt.authority is not None else None
        first, timeline = tl.page(max(0, tl.count - TIMELINE_ON_CONNECT), TIMELINE_ON_CONNECT) if tl else (0, [])
        nodes, edges = self._view
        return {
            "type": "full",
            "server_time": time.time() * 1e3,
            "role": role,
            "can_command": role != OBSERVER,
            "autonomy": None if rt.authority is None else rt.authority.mode,
            "graph": {"nodes": nodes, "edges": edges},
            "map": self._map,
            "path": list(self._path),
            "timeline": {"first": first, "entries": timeline},
            "pictures": dict(self._pictures),
        } | {k: v for k, v in self._last.items()}

    @staticmethod
    def _encode(message: dict) -> str:
        return json.dumps(json_safe(message), allow_nan=False, separators=(",", ":"))

    # -- the gathering loop ------------------------------------------------------------
    async def _run(self) -> None:
        while not self.closed.is_set():
            await asyncio.sleep(PERIOD)
            if not self.subscribers:
                self._follow_path()
                continue
            try:
                t0 = time.perf_counter()
                update, view = await asyncio.to_thread(self._gather, self._ticks)
                self.gather_ms.append((time.perf_counter() - t0) * 1e3)
            except Exception:
                log.exception("console: gathering the picture failed; trying again")
                await asyncio.sleep(1.0)
                continue
            self._ticks += 1
            if view is not None:
                self._view = view
            if update is None:
                continue
            for sub in list(self.subscribers):
                try:
                    sub.queue.put_nowait(update)
                except asyncio.QueueFull:  # fallen behind: it reconnects to a fresh full picture
                    self.subscribers.discard(sub)
                    with contextlib.suppress(asyncio.QueueFull, asyncio.QueueEmpty):
                        sub.queue.get_nowait()
                        sub.queue.put_nowait(None)

    def _gather(self, tick: int) -> tuple[str | None, tuple | None]:
        """On a worker thread: what changed since the last gathering, encoded once for all."""
        rt = self.runtime
        out: dict = {"type": "update", "server_time": time.time() * 1e3}
        st = rt.robot.state()
        x, y, yaw = (float(v) for v in st.base_pose)
        out["robot"] = {"x": round(x, 3), "y": round(y, 3), "yaw": round(yaw, 3), "time": st.time}
        if self._follow_path(x, y):
            out["path_point"] = self._path[-1]
        c = rt.control
        changed: dict[str, object] = {
            "estop": rt.estops.snapshot(),
            "control": {
                "mode": c.commander(),
                "hold": c.hold_reason,
                "holder": rt.sessions[rt.arbiter.holder].name if rt.arbiter.holder in rt.sessions else None,
                "faults": dict(rt.faults),
                "lease": None if (lease := rt.robot.lease()) is None else lease.snapshot(),
            },
            # The record's head as it grows, kept by every console: deleting the newest
            # files with their entries shows against it (`teleop record verify --head`).
            "record": None if rt.record is None else rt.record.recorder.manifest.head,
        }
        view = None
        a = rt.authority
        if a is not None:
            snap = a.snapshot()
            changed["authority"] = {k: v for k, v in snap.items() if k != "autonomy"}
            if a.autonomy is not None:
                changed["intent"] = a.autonomy.intent()
                changed["behaviors"] = a.autonomy.behaviors_here()
            request = snap.get("request")
            if request is not None and request["id"] not in self._pictures:
                picture = self.picture()
                if picture is not None:
                    self._pictures[request["id"]] = picture
                    while len(self._pictures) > PICTURES:
                        self._pictures.pop(next(iter(self._pictures)))
                    out["picture"] = {"request": request["id"], "jpeg": picture}
            tl = a.handover.timeline
            if tl.count > self._timeline_next:
                first, entries = tl.page(self._timeline_next, 500)
                self._timeline_next = first + len(entries)
                out["timeline"] = {"first": first, "entries": entries}
            if a.autonomy is None:
                rev, change, view = a.store.since(self._graph_rev)
                if rev != self._graph_rev and change is None:  # fallen behind the log
                    change = graph_view.diff(self._view, view)
                self._graph_rev = rev
                if change:
                    out["graph"] = change
            elif tick >= self._graph_due:
                t0 = time.perf_counter()
                view = self._graph_view()
                if view is not None:
                    change = graph_view.diff(self._view, view)
                    if change is not None:
                        out["graph"] = change
                # A small graph is diffed every gathering, a large one less often (within the
                # budget, by its usual cost: one slow diff must not delay the next ones).
                self._graph_cost = 0.8 * self._graph_cost + 0.2 * (time.perf_counter() - t0)
                skip = math.ceil(self._graph_cost / (GRAPH_BUDGET * PERIOD))
                self._graph_due = tick + min(max(1, skip), GRAPH_MAX_SKIP)
            if tick % MAP_EVERY == 0 and a.autonomy is not None:
                with a.autonomy.lock:
                    grid = a.autonomy.recorder.map
                    crc = zlib.crc32(grid.cells.tobytes())
                    if crc != self._map_crc:
                        self._map_crc = crc
                        self._map = out["map"] = map_picture(grid)
        if tick % LINKS_EVERY == 0:
            changed["links"] = self._links()
        for k, v in changed.items():
            if self._last.get(k) != v:
                self._last[k] = out[k] = v
        return self._encode(out), view

    def _follow_path(self, x: float | None = None, y: float | None = None) -> bool:
        """The robot's path, one point every PATH_STEP (halved in density when long)."""
        if x is None or y is None:
            x, y, _ = (float(v) for v in self.runtime.robot.state().base_pose)
        if self._path and np.hypot(x - self._path[-1][0], y - self._path[-1][1]) < PATH_STEP:
            return False
        self._path.append([round(x, 2), round(y, 2)])
        if len(self._path) > PATH_POINTS:
            self._path = self._path[::2] + ([self._path[-1]] if len(self._path) % 2 == 0 else [])
        return True

    def _graph_view(self) -> tuple[dict, dict] | None:
        a = self.runtime.authority
        if a is None or a.autonomy is None:
            return None
        with a.autonomy.lock:
            return graph_view.light_view(a.autonomy.graph)

    def _links(self) -> list[dict]:
        rt = self.runtime
        out = []
        for s in list(rt.sessions.values()):
            recent = list(s.frame_latency)[-60:]
            g2g = sorted((r[5] - r[1]) * 1e3 for r in recent)
            link = s.link or {}
            out.append(
                {
                    "name": s.name,
                    "holder": rt.arbiter.is_holder(s.id),
                    "connected": s.connected,
                    "rtt_ms": link.get("rtt_ms"),
                    "loss": link.get("loss"),
                    "fps": link.get("fps"),
                    "sent_kbps": None if "sent_kbps" not in link else round(link["sent_kbps"]),
                    "quality": link.get("quality"),
                    "g2g_ms": None if not g2g else {"p50": g2g[len(g2g) // 2], "p95": g2g[int(len(g2g) * 0.95)]},
                }
            )
        return out

    # -- pictures ----------------------------------------------------------------------
    def _flat_view_of(self, frame) -> FlatView:
        if self._flat is None or self._flat.lens != frame.lens:
            self._flat = FlatView(frame.lens)
        return self._flat

    def flat_jpeg(self) -> bytes | None:
        """The newest left eye as a flat JPEG (made once per camera frame, whoever asks)."""
        frame = self.runtime.camera.latest()
        if frame is None:
            return None
        with self._flat_lock:
            cached = self._flat_jpeg
            if cached is not None and cached[0] == frame.frame_number:
                return cached[1]
            data = jpeg(self._flat_view_of(frame).render(left_eye(frame.image, frame.lens)))
            self._flat_jpeg = (frame.frame_number, data)
            return data

    def picture(self) -> str | None:
        data = self.flat_jpeg()
        return None if data is None else base64.b64encode(data).decode()

    async def video(self, is_disconnected):
        """multipart/x-mixed-replace JPEGs of the flat view, for an <img>, at VIDEO_FPS."""
        while not self.closed.is_set():
            data = await asyncio.to_thread(self.flat_jpeg)
            if data is not None:
                yield (
                    b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: "
                    + str(len(data)).encode()
                    + b"\r\n\r\n"
                    + data
                    + b"\r\n"
                )
            await asyncio.sleep(1.0 / VIDEO_FPS)
            if await is_disconnected():
                break

    # -- commands ------------------------------------------------------------------------
    def command(self, role: str, console: str, name: str, body: dict) -> dict:
        """One console command, on the event loop: checked against the credential, then the
        authority; every one is stamped with who sent it."""
        kind = body.get("type")
        if kind not in COMMANDS:
            raise CommandRefused(f"unknown command {kind!r}; one of {', '.join(COMMANDS)}", 422)
        if role == OBSERVER and kind not in OBSERVER_MAY:
            raise CommandRefused(f"the observer credential watches: it may stop the robot, not {kind}", 403)
        if self.issued.get(console) != role:
            raise CommandRefused("this console id was not issued to this credential: open the console again", 403)
        rt = self.runtime
        by = f"console {name} ({role})"
        endpoint = f"console:{role}:{console}"  # a stop is owned by the credential and the server's id
        if kind == "estop":
            rt.estop(endpoint, by, f"e-stop from the console of {name}")
            return {"estop": rt.estops.snapshot()}
        if kind == "reset":
            try:
                rt.reset_estop(endpoint, by, body.get("confirm"), supervisor=role == "supervisor")
            except ResetRefused as e:
                raise CommandRefused(str(e), 403) from None
            return {"estop": rt.estops.snapshot()}
        a = rt.authority
        if a is None:
            raise CommandRefused(f"{kind}: this server runs without autonomy")
        h = a.handover
        if kind == "take_over":
            t = h.event("take_over", by)
        elif kind == "answer":
            if body.get("answer") not in ("accept", "decline"):
                raise CommandRefused("answer: accept or decline", 422)
            t = h.event(body["answer"], by, id=str(body.get("request")))
        elif kind in ("release", "select_job", "select_behavior"):
            level = {"select_job": 2, "select_behavior": 3}.get(kind) or _int(body.get("level"), "level")
            if level not in (1, 2, 3):
                raise CommandRefused("release: level 1, 2 or 3", 422)
            self._not_from_the_headset(role, name, kind, body)
            try:
                if body.get("job") is not None or kind == "select_job":
                    target = str(body.get("job") or body.get("node"))
                    a.choose_job(target, level, by)
                    if a.autonomy is not None:
                        a.handover.timeline.add("job_selected_by", target=target, by=by)
                if body.get("behavior") is not None:
                    self._autonomy(a).select_behavior(str(body.get("target")), str(body["behavior"]))
            except KeyError as e:
                raise CommandRefused(str(e.args[0]) if e.args else "no such node", 422) from None
            s = h.state
            if s.commander == "autonomy" and s.level == level:
                return {"authority": a.snapshot()}  # already there: the choice is enough
            t = h.event("release", by, level=level)
        if not t.accepted:
            raise CommandRefused(f"{kind}: {t.reason}")
        return {"authority": a.snapshot()}

    def _not_from_the_headset(self, role: str, name: str, kind: str, body: dict) -> None:
        """A click never takes the robot from an operator who holds it in the headset: only
        the supervisor may, confirmed, and the headset is told before anything changes."""
        rt = self.runtime
        holder = rt.sessions.get(rt.arbiter.holder or "")
        if holder is None or rt.authority is None or rt.authority.handover.commander != "operator":
            return  # the autonomy commands, or nobody holds the headset: nothing is taken
        if role != "supervisor":
            raise CommandRefused(
                f"{kind}: the operator {holder.name} commands from the headset; a console does not take the "
                "robot from them (ask them to release, or the supervisor may take it, confirmed)",
                409,
            )
        if body.get("confirm") != "take":
            raise CommandRefused(
                f'{kind}: the operator {holder.name} commands from the headset: confirm ("confirm": "take") '
                "to take the robot from them",
                409,
            )
        rt.broadcast({"type": "notice", "message": f"the supervisor ({name}) takes the robot from the headset: {kind}"})

    @staticmethod
    def _autonomy(a):
        if a.autonomy is None:
            raise CommandRefused("choosing a job needs the built-in autonomy")
        return a.autonomy


def _int(x, what: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise CommandRefused(f"{what} must be an integer", 422)
    return x
