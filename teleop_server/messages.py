"""The data-channel wire format, and its validation.

Every message is JSON. A message that is too big, too frequent, not JSON, of an
unknown type, or carries a non-finite or out-of-range number is rejected with a
reason, counted, and dropped; it never reaches the robot and never raises past here.
Poses are in WebXR local-floor coordinates (y up, -z forward), quaternions (x, y, z, w).
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from dataclasses import dataclass, field

MAX_POSE_BYTES = 4096
NOT_A_POSE = "not a pose message"
#: What the pose channel carries besides poses: frequent messages the next one replaces
#: (heartbeats, frame reports). Commands only ever come on the reliable channel.
UNRELIABLE_TYPES = frozenset({"heartbeat", "frames"})
MAX_CONTROL_BYTES = 16384
MAX_POSITION = 50.0  # m from the XR origin
HANDS = ("left", "right")
CONTROL_TYPES = frozenset(
    {
        "heartbeat",
        "ping",
        "take_control",
        "release_control",
        "frames",
        "handover_answer",
        "release_to_autonomy",
        "select_job",
        "estop",
        "reset",
        "power",
        "lease",
        "hello",
    }
)


class MessageError(ValueError):
    """A message that must be dropped; str() is the reason that is counted."""


@dataclass(frozen=True)
class Pose:
    """A position and a unit quaternion (x, y, z, w), WebXR frame."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


@dataclass(frozen=True)
class HandInput:
    """One controller in a pose message: pose, grip, trigger, thumbstick, buttons."""

    pose: Pose
    grip: float  # 0..1
    trigger: float  # 0..1
    buttons: tuple[bool, ...] = ()
    axes: tuple[float, ...] = ()  # thumbstick x, y (x right, y down), as in the WebXR gamepad

    @property
    def thumbstick(self) -> tuple[float, float]:
        """The thumbstick: xr-standard puts it on axes 2, 3 (0, 1 on simpler pads)."""
        if len(self.axes) >= 4:
            return self.axes[2], self.axes[3]
        if len(self.axes) >= 2:
            return self.axes[0], self.axes[1]
        return 0.0, 0.0


@dataclass(frozen=True)
class PoseMessage:
    """One validated pose message from the page: client time, head and hands."""

    seq: int
    t: float  # client wall clock, ms since the epoch
    source: str  # "xr" (headset) or "desktop" (the fallback page)
    head: Pose | None = None
    hands: dict[str, HandInput] = field(default_factory=dict)


@dataclass(frozen=True)
class ControlMessage:
    """One validated message on the reliable control channel: its type and body."""

    type: str
    body: dict


def decode(raw, limit: int) -> dict:
    """The wire's bytes or text as a JSON object, at most `limit` bytes, decoded once."""
    if isinstance(raw, bytes):
        if len(raw) > limit:
            raise MessageError("too large")
        try:
            raw = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise MessageError("not UTF-8") from None
    if not isinstance(raw, str):
        raise MessageError("not text")
    if len(raw) > limit:
        raise MessageError("too large")
    try:
        msg = json.loads(raw, parse_constant=lambda c: float("nan"), object_pairs_hook=_unique_keys)
    except MessageError:
        raise
    except (ValueError, RecursionError):
        raise MessageError("not JSON") from None
    if not isinstance(msg, dict):
        raise MessageError("not an object")
    return msg


def _unique_keys(pairs: list) -> dict:
    """A JSON object whose keys are all different: a repeated key is ambiguous, not "last wins"."""
    out = dict(pairs)
    if len(out) != len(pairs):
        raise MessageError("a key is repeated")
    return out


def _number(x, what: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise MessageError(f"{what} is not a number")
    try:
        x = float(x)
    except OverflowError:  # an integer beyond any float
        raise MessageError(f"{what} out of range") from None
    if not math.isfinite(x):
        raise MessageError(f"{what} is not finite")
    if not lo <= x <= hi:
        raise MessageError(f"{what} out of range")
    return x


def _vector(x, n: int, what: str, bound: float) -> tuple[float, ...]:
    if not isinstance(x, list) or len(x) != n:
        raise MessageError(f"{what} must be {n} numbers")
    return tuple(_number(v, what, -bound, bound) for v in x)


def _pose(x, what: str) -> Pose:
    if not isinstance(x, dict):
        raise MessageError(f"{what} is not an object")
    p = _vector(x.get("p"), 3, f"{what}.p", MAX_POSITION)
    q = _vector(x.get("q"), 4, f"{what}.q", 1.5)
    norm = math.sqrt(sum(v * v for v in q))
    if not 0.5 < norm < 1.5:
        raise MessageError(f"{what}.q is not a unit quaternion")
    return Pose((p[0], p[1], p[2]), (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm))


def _hand(x, what: str) -> HandInput:
    if not isinstance(x, dict):
        raise MessageError(f"{what} is not an object")
    buttons = x.get("buttons", [])
    axes = x.get("axes", [])
    if not isinstance(buttons, list) or len(buttons) > 16 or not all(isinstance(b, bool) for b in buttons):
        raise MessageError(f"{what}.buttons must be at most 16 booleans")
    if not isinstance(axes, list) or len(axes) > 8:
        raise MessageError(f"{what}.axes must be at most 8 numbers")
    return HandInput(
        pose=_pose(x, what),
        grip=_number(x.get("grip", 0.0), f"{what}.grip", 0.0, 1.0),
        trigger=_number(x.get("trigger", 0.0), f"{what}.trigger", 0.0, 1.0),
        buttons=tuple(buttons),
        axes=tuple(_number(a, f"{what}.axes", -1.0, 1.0) for a in axes),
    )


def parse_pose(raw) -> PoseMessage:
    """A pose message from the wire (bytes or text)."""
    return pose_from(decode(raw, MAX_POSE_BYTES))


def pose_from(msg: dict) -> PoseMessage:
    """A decoded message checked as a pose."""
    if msg.get("type") != "pose":
        raise MessageError(NOT_A_POSE)
    seq = msg.get("seq")
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < 2**53:
        raise MessageError("seq must be a non-negative integer")
    source = msg.get("source", "xr")
    if source not in ("xr", "desktop"):
        raise MessageError("unknown source")
    head = _pose(msg["head"], "head") if msg.get("head") is not None else None
    hands_in = msg.get("hands", {})
    if not isinstance(hands_in, dict) or not set(hands_in) <= set(HANDS):
        raise MessageError("hands must map left/right to inputs")
    hands = {k: _hand(v, k) for k, v in hands_in.items() if v is not None}
    return PoseMessage(seq=seq, t=_number(msg.get("t"), "t", 0.0, 1e14), source=source, head=head, hands=hands)


def parse_control(raw) -> ControlMessage:
    """A control message from the wire (bytes or text)."""
    return control_from(decode(raw, MAX_CONTROL_BYTES))


def control_from(msg: dict) -> ControlMessage:
    """A decoded message checked as a control message of a known type."""
    kind = msg.get("type")
    if not isinstance(kind, str) or kind not in CONTROL_TYPES:
        raise MessageError("unknown message type")
    if "t" in msg:
        _number(msg["t"], "t", 0.0, 1e14)
    check = _CHECKS.get(kind)
    if check is not None:
        check(msg)
    return ControlMessage(kind, msg)


def _check_frames(msg: dict) -> None:
    items = msg.get("items")
    if not isinstance(items, list) or len(items) > 256:
        raise MessageError("frames.items must be a list of at most 256 reports")
    for it in items:
        if not isinstance(it, list) or len(it) not in (3, 6, 7):
            raise MessageError(
                "a frame report is [marker, presented_ms, decoded_ms] "
                "(+ [received_ms, processing_ms, presentation_ms] (+ [rtp_timestamp]))"
            )
        _number(it[0], "marker", 0, 2**20)
        _number(it[1], "presented", 0.0, 1e14)
        _number(it[2], "decoded", 0.0, 1e14)
        if len(it) == 6:
            _number(it[3], "received", 0.0, 1e14)
            _number(it[4], "processing", 0.0, 1e4)
            _number(it[5], "presentation", 0.0, 1e14)
        if len(it) == 7:
            _number(it[6], "rtp_timestamp", 0, 2**32 - 1)


def _check_release(msg: dict) -> None:
    _number(msg.get("level"), "level", 1, 3)


def _check_answer(msg: dict) -> None:
    if msg.get("answer") not in ("accept", "decline"):
        raise MessageError("answer must be accept or decline")
    if not isinstance(msg.get("request"), str) or len(msg["request"]) > 64:
        raise MessageError("request must be an id")


def _check_ping(msg: dict) -> None:
    ping_id = msg.get("id")
    if ping_id is not None and not (
        (isinstance(ping_id, int) and not isinstance(ping_id, bool) and 0 <= ping_id < 2**53)
        or (isinstance(ping_id, str) and len(ping_id) <= 64)
    ):
        raise MessageError("ping id must be a small number or a short string")


def _check_reset(msg: dict) -> None:
    if not isinstance(msg.get("confirm"), str) or len(msg["confirm"]) > 16:
        raise MessageError('reset needs its confirmation ("confirm": "reset")')


def _check_power(msg: dict) -> None:
    if not isinstance(msg.get("on"), bool):
        raise MessageError('power needs "on": true or false')


def _check_lease(msg: dict) -> None:
    owner = msg.get("from")
    if owner is not None and (not isinstance(owner, str) or not 0 < len(owner) <= 128):
        raise MessageError('lease needs "from": the holder the operator was shown (a name), or null when free')


def _check_job(msg: dict) -> None:
    if not isinstance(msg.get("job"), str) or len(msg["job"]) > 128:
        raise MessageError("job must be an id")


#: What each control message's type must carry besides its type (and `t`).
_CHECKS = {
    "frames": _check_frames,
    "release_to_autonomy": _check_release,
    "handover_answer": _check_answer,
    "ping": _check_ping,
    "reset": _check_reset,
    "power": _check_power,
    "lease": _check_lease,
    "select_job": _check_job,
}


def json_safe(x):
    """A copy with non-finite floats as null and numpy values as plain ones: strict JSON."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if hasattr(x, "tolist"):
        return json_safe(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def dumps(x) -> str:
    return json.dumps(json_safe(x), allow_nan=False)


def dumps_in_pieces(x: dict, piece: int = 256) -> str:
    """Strict JSON of a large dict of lists, encoded a few hundred items at a time.

    One json.dumps of a large document holds the GIL from start to end (the C encoder
    never lets go), starving the control loop and the event loop beside it; many short
    calls let the interpreter switch threads between them."""
    parts = []
    for key, value in x.items():
        if isinstance(value, (list, tuple)) and len(value) > piece:
            items = [
                json.dumps(json_safe(list(value[i : i + piece])), allow_nan=False)[1:-1]
                for i in range(0, len(value), piece)
            ]
            parts.append(f"{json.dumps(str(key))}: [{', '.join(i for i in items if i)}]")
        else:
            parts.append(f"{json.dumps(str(key))}: {dumps(value)}")
    return "{" + ", ".join(parts) + "}"


class RateLimit:
    """A token bucket: at most `rate` messages a second, bursts up to `burst`."""

    def __init__(self, rate: float, burst: float, now: float | None = None):
        self.rate, self.burst = rate, burst
        self._tokens = burst
        self._t = time.monotonic() if now is None else now

    def allow(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        self._tokens = min(self.burst, self._tokens + max(0.0, now - self._t) * self.rate)
        self._t = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


class Rejections(Counter):
    """Dropped messages by reason."""

    def add(self, reason: str) -> None:
        self[reason] += 1

    @property
    def total(self) -> int:  # type: ignore[override]  # read as a figure, never called
        return sum(self.values())
