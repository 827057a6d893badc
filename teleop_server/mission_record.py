"""What the server records of a run (`teleop serve --record DIR`): taps into a
`recording.session.SessionRecorder`.

- the stereo video as the H.264 access units the first streaming encoder sent
  (`/video/stereo`, with each eye's lens as `/camera/{left,right}/calibration`);
- the robot's state, its body in the world (`/tf`), and what the control loop last asked
  of it (arm targets, gripper, base velocity and its source: the pedal or a stick), at
  20 Hz from a thread of its own;
- the operator's head and controllers as they arrive (`/operator/head`,
  `/operator/{left,right}`, with grip, trigger, sticks and buttons on `/operator/input`);
- every authority transition, the autonomy's requests and answers among them
  (`/authority`), the S-graph's summary and hazards each second (`/sgraph`) and the
  whole graph (without the places' local grids) when it has grown, at most every 10 s
  (`/sgraph/graph`), the server's log
  (`/log`).

Nothing here runs on the control or video paths but a queue put.
"""

from __future__ import annotations

import logging
import math
import platform
import threading
import time
from importlib import metadata
from pathlib import Path

from teleop_recording.session import LiveView, RecordingSettings, SessionRecorder
from teleop_server.hosts import RecordHost

log = logging.getLogger(__name__)

SAMPLE_HZ = 20.0


def _ns(t: float) -> int:
    return int(t * 1e9)


def annexb_has_idr(data: bytes) -> bool:
    """Whether an Annex B access unit holds an IDR slice (NAL type 5): a keyframe."""
    i = data.find(b"\x00\x00\x01")
    while 0 <= i < len(data) - 3:
        if data[i + 3] & 0x1F == 5:
            return True
        i = data.find(b"\x00\x00\x01", i + 3)
    return False


class _LogToRecord(logging.Handler):
    def __init__(self, recorder: SessionRecorder):
        super().__init__(level=logging.INFO)
        self.recorder = recorder

    def emit(self, record: logging.LogRecord) -> None:
        from foxglove.messages import Log, LogLevel, Timestamp

        level = {
            logging.DEBUG: LogLevel.Debug,
            logging.INFO: LogLevel.Info,
            logging.WARNING: LogLevel.Warning,
            logging.ERROR: LogLevel.Error,
            logging.CRITICAL: LogLevel.Fatal,
        }.get(record.levelno, LogLevel.Unknown)
        t = _ns(record.created)
        try:
            message = record.getMessage()
        except Exception:
            message = str(record.msg)
        self.recorder.log(
            t,
            Log(
                timestamp=Timestamp(sec=t // 10**9, nsec=t % 10**9),
                level=level,
                message=message,
                name=record.name,
                file=record.filename,
                line=record.lineno,
            ),
        )


def _operator_messages(t: int, session: str, msg) -> list:
    from foxglove.messages import Pose, PoseInFrame, Quaternion, Timestamp, Vector3

    stamp = Timestamp(sec=t // 10**9, nsec=t % 10**9)

    def frame(p):
        (x, y, z), (qx, qy, qz, qw) = p.position, p.orientation
        return PoseInFrame(
            timestamp=stamp,
            frame_id="xr_local",
            pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
        )

    out = [("pose", "/operator/head", frame(msg.head))] if msg.head is not None else []
    inputs = {}
    for side, h in msg.hands.items():
        out.append(("pose", f"/operator/{side}", frame(h.pose)))
        inputs[side] = {"grip": h.grip, "trigger": h.trigger, "axes": list(h.axes), "buttons": list(h.buttons)}
    out.append(("json", "/operator/input", {"session": session, "seq": msg.seq, "source": msg.source, "hands": inputs}))
    return out


class MissionRecord:
    """The run's record: started with the server, closed with it."""

    def __init__(self, runtime: RecordHost, root: Path, settings: RecordingSettings | None = None):
        self.rt = runtime
        cfg = runtime.config
        self._raw_seq: dict[str, object] = {}  # each input device's last recorded sample
        folder = Path(root) / time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        try:
            version = metadata.version("spot-immersive-teleop")
        except metadata.PackageNotFoundError:
            version = "unknown"
        self.operators: list[str] = []
        self.live = LiveView(cfg.foxglove_port) if cfg.foxglove_port is not None else None
        if self.live is not None:
            log.warning("the live Foxglove view: ws://127.0.0.1:%d (this machine only)", self.live.port)
        self.recorder = SessionRecorder(
            folder,
            {
                "server": platform.node(),
                "software": f"teleop {version}",
                "robot": cfg.robot,
                "camera": cfg.camera,
                "projection": cfg.video.projection,
                "autonomy": cfg.autonomy,
            },
            settings,
            on_error=self._failed,
            live=self.live,
            key=Path(cfg.record_key).read_bytes() if cfg.record_key else None,
        )
        self._video_encoder: int | None = None
        self._video_seen = 0.0
        self._calibrated = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, name="record-sampler", daemon=True)
        self._log = _LogToRecord(self.recorder)

    @property
    def folder(self) -> Path:
        return self.recorder.folder

    def start(self) -> None:
        logging.getLogger().addHandler(self._log)
        if self.rt.authority is not None:
            self.rt.authority.handover.listen(self._authority)
        self._thread.start()
        log.info("recording to %s", self.folder)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        logging.getLogger().removeHandler(self._log)
        self.recorder.close(operators=self.operators)

    def _failed(self, message: str) -> None:
        loop = self.rt.loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self.rt.broadcast, {"type": "error", "message": message})

    # -- taps (called on other threads) ----------------------------------------------
    def keyframe_wanted(self) -> bool:
        """Asked by the encoder before each frame: the recorder wants a file to start."""
        wanted = self.recorder.keyframe_wanted
        if wanted.is_set():
            wanted.clear()
            return True
        return False

    def access_unit(self, encoder_id: int, capture_time: float | None, data: bytes) -> None:
        """An encoded frame, as streamed. One encoder's stream is recorded; when it stops
        (its viewer left) the next encoder's is, from its next keyframe."""
        now = time.monotonic()
        if self._video_encoder != encoder_id:
            if self._video_encoder is not None and now - self._video_seen < 2.0:
                return
            self._video_encoder = encoder_id
            self.recorder.keyframe_wanted.set()
        self._video_seen = now
        self._calibrate()
        t = capture_time if capture_time is not None else time.time()
        self.recorder.video("/video/stereo", _ns(t), data, annexb_has_idr(data))

    def pose(self, session, msg) -> None:
        """A pose message as it arrived (the messages are made on the writer's thread)."""
        t = _ns(time.time())
        name = session.name
        self.recorder.later(t, lambda: _operator_messages(t, name, msg))

    def _authority(self, transition, source: str) -> None:
        s = transition.after
        if transition.accepted and s.commander == "operator" and self.rt.arbiter.holder:
            holder = self.rt.sessions.get(self.rt.arbiter.holder)
            if holder is not None and holder.name not in self.operators:
                self.operators.append(holder.name)
        self.recorder.json(
            "/authority",
            _ns(time.time()),
            {
                "event": transition.event,
                "source": source,
                "accepted": transition.accepted,
                "reason": transition.reason,
                "commander": s.commander,
                "level": s.level,
                "pending": None if s.pending is None else {"id": s.pending.id, "reason": s.pending.reason},
                "estopped": s.estopped,
                "link": s.link,
                "returning": s.returning,
            },
        )

    def _calibrate(self) -> None:
        if self._calibrated:
            return
        lenses = getattr(self.rt.frames, "lenses", None)
        if not lenses:
            return
        if getattr(self.rt.frames, "projection", "fisheye") != "fisheye":
            # A VR180 eye is no camera model a calibration message has: none rather than a lens
            # that does not describe the picture (the session's manifest says the projection).
            log.info("recording: the stream is %s, so no camera calibration is recorded", self.rt.frames.projection)
            self._calibrated = True
            return
        from foxglove.messages import CameraCalibration, Timestamp

        t = _ns(time.time())
        for side, lens in zip(("left", "right"), lenses):
            f = lens.radius / math.radians(lens.fov_deg / 2)  # equidistant: r = f theta
            k = [f, 0.0, lens.cx, 0.0, f, lens.cy, 0.0, 0.0, 1.0]
            self.recorder.calibration(
                f"/camera/{side}/calibration",
                t,
                CameraCalibration(
                    timestamp=Timestamp(sec=t // 10**9, nsec=t % 10**9),
                    frame_id=f"{side}_eye",
                    width=lens.width,
                    height=lens.height,
                    distortion_model="kannala_brandt",
                    D=list(lens.distortion) or [0.0, 0.0, 0.0, 0.0],
                    K=k,
                    R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                    P=[f, 0.0, lens.cx, 0.0, 0.0, f, lens.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
                ),
            )
        self._calibrated = True

    # -- the sampler thread ----------------------------------------------------------
    def _sample(self) -> None:
        period = 1.0 / SAMPLE_HZ
        graph = _GraphSampler()
        while not self._stop.wait(period):
            try:
                now = time.time()
                t = _ns(now)
                st = self._sample_robot(t)
                x, y, yaw = (float(v) for v in st.base_pose)
                self.recorder.transform("/tf", t, _body_transform(t, x, y, float(st.base_height), yaw))
                if self.rt.authority is not None and self.rt.authority.autonomy is not None:
                    graph.sample(self.recorder, self.rt.authority.autonomy, now, t)
            except Exception:
                log.exception("recording: a sample failed")

    def _sample_robot(self, t: int):
        """The robot's state, what it was last asked, and each device's new raw reading."""
        st = self.rt.robot.state()
        c = self.rt.control
        cmd = c.arm_command
        self.recorder.json(
            "/robot/state",
            t,
            {
                "robot_time": st.time,
                "base_pose": st.base_pose.tolist(),
                "base_velocity": st.base_velocity.tolist(),
                "arm_q": st.arm_q.tolist(),
                "arm_dq": st.arm_dq.tolist(),
                "gripper": st.gripper_opening,
                "fault": self.rt.robot.fault(),
            },
        )
        self.recorder.json(
            "/robot/command",
            t,
            {
                "commander": c.commander(),
                "engaged": c.engaged,
                "hold": c.hold_reason,
                "arm_q": None if cmd is None else [float(v) for v in cmd.q],
                "gripper": None if cmd is None else float(cmd.gripper),
                "base_velocity": list(c.base_velocity),
                "base_source": c.base_source,
                "estopped": self.rt.estops.engaged,
            },
        )
        for device in c.inputs:
            raw = device.raw_reading()
            if raw is not None and raw.get("seq") != self._raw_seq.get(device.name):
                self._raw_seq[device.name] = raw.get("seq")
                self.recorder.json(f"/input/{device.name}", t, raw)
        return st


def _body_transform(t: int, x: float, y: float, z: float, yaw: float):
    from foxglove.messages import FrameTransform, Quaternion, Timestamp, Vector3

    return FrameTransform(
        timestamp=Timestamp(sec=t // 10**9, nsec=t % 10**9),
        parent_frame_id="world",
        child_frame_id="body",
        translation=Vector3(x=x, y=y, z=z),
        rotation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
    )


class _GraphSampler:
    """The built-in autonomy's graph in the record: a summary with its hazards each second,
    and the whole graph (lossless) when it has grown, at most every 10 s."""

    def __init__(self) -> None:
        self.last_summary, self.last_full, self.last_edges = 0.0, 0.0, -1

    def sample(self, recorder, auto, now: float, t: int) -> None:
        if now - self.last_summary < 1.0:
            return
        self.last_summary = now
        with auto.lock:
            g = auto.graph
            summary = g.summary() | {
                "hazards": {
                    o: {
                        "label": g.node(o)["label"],
                        "status": g.node(o)["status"],
                        "position": [float(v) for v in g.node(o)["position"]],
                    }
                    for o in g.nodes("object")
                    if g.node(o)["label"] in ("bottle", "person", "chemical_container")
                }
            }
        recorder.json("/sgraph", t, summary)
        if summary["edges"] != self.last_edges and now - self.last_full >= 10.0:
            with auto.lock:
                full = auto.graph.to_dict()
            for node in full["nodes"]:  # the places' local grids are the map's, not the graph's
                node.pop("grid", None)
            recorder.json("/sgraph/graph", t, full)
            self.last_full, self.last_edges = now, summary["edges"]
