"""One recorded session: MCAP files written with the Foxglove SDK, off the callers' paths.

Callers (the encoder, the control loop, the network thread) hand over messages with
`video`, `calibration`, `pose`, `transform`, `json` and `log`; each is a non-blocking
put on a bounded queue (a full queue drops the message and counts it, never slows the
caller). One thread writes. The video is the very H.264 access units that were
streamed (Annex B; the encoder repeats SPS/PPS with every keyframe), and every file
starts at a keyframe so it plays alone: when a file is due to close by size or age, the
recorder asks the encoder for a keyframe and rotates on it. What every file needs to
be read alone (the lens calibration, the session's description) is written again at
the top of each. A write that fails (the disk full, the folder gone) stops the
recording with a message for the operator (`on_error`); nothing else stops with it.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import logging
import os
import queue
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from teleop_recording.manifest import Manifest

log = logging.getLogger(__name__)


@dataclass
class RecordingSettings:
    """When a file closes and how much may wait for the writer."""

    max_bytes: int = 256 * 1024 * 1024
    max_seconds: float = 600.0
    # Messages reach the disk a chunk at a time (zstd-compressed): at most this much
    # (uncompressed) is lost if the server dies, and sizes are counted as chunks land.
    chunk_bytes: int = 256 * 1024
    compression: str = "zstd"  # or "none"
    queue_size: int = 4000  # messages waiting; more are dropped and counted
    keyframe_wait: float = 5.0  # s a due rotation waits for a keyframe before closing anyway
    min_free_bytes: int = 64 * 1024 * 1024  # the recording stops, saying so, before its disk has less


class _CountingFile:
    """The file under the MCAP writer: counts bytes and keeps the first write error, so a
    disk that fills is seen here, whatever the writer underneath does with it."""

    def __init__(self, path: Path):
        self.f = open(path, "xb")
        self.bytes = 0
        self.error: OSError | None = None

    def write(self, data) -> int:
        try:
            n = self.f.write(data)
        except OSError as e:
            self.error = self.error or e
            raise
        self.bytes += n
        return n

    def seek(self, offset: int, whence: int = 0) -> int:
        return self.f.seek(offset, whence)

    def tell(self) -> int:
        return self.f.tell()

    def flush(self) -> None:
        try:
            self.f.flush()
        except OSError as e:
            self.error = self.error or e
            raise

    def close(self) -> None:
        """Synced before it closes: a file the manifest lists is on the disk, power cut or not."""
        try:
            self.f.flush()
            os.fsync(self.f.fileno())
        except (OSError, ValueError) as e:
            self.error = self.error or (e if isinstance(e, OSError) else None)
        try:
            self.f.close()
        except OSError as e:
            self.error = self.error or e


@dataclass
class _Item:
    kind: str  # video, calibration, pose, transform, json, log
    topic: str
    time_ns: int
    payload: object
    keyframe: bool = False


def _channel(channels: dict, context, item: _Item):
    """The topic's channel in a Foxglove context: a Foxglove schema for what has one, a
    named JSON schema for the rest."""
    ch = channels.get(item.topic)
    if ch is None:
        import foxglove
        from foxglove import channels as fc

        kinds = {
            "video": fc.CompressedVideoChannel,
            "calibration": fc.CameraCalibrationChannel,
            "pose": fc.PoseInFrameChannel,
            "transform": fc.FrameTransformChannel,
            "log": fc.LogChannel,
        }
        if item.kind in kinds:
            ch = kinds[item.kind](item.topic, context=context)
        else:
            name = "teleop" + item.topic.replace("/", ".")
            schema = foxglove.Schema(
                name=name, encoding="jsonschema", data=json.dumps({"type": "object", "title": name}).encode()
            )
            ch = foxglove.Channel(item.topic, schema=schema, message_encoding="json", context=context)
        channels[item.topic] = ch
    return ch


class LiveView:
    """The Foxglove WebSocket server on this machine (`--foxglove PORT`): a supervisor's
    Foxglove app sees the session as it is recorded."""

    def __init__(self, port: int, host: str = "127.0.0.1"):
        import foxglove

        self.context = foxglove.Context()
        self.server = foxglove.start_server(name="teleop", host=host, port=port, context=self.context)
        self.port = self.server.port
        self.channels: dict[str, object] = {}

    def write(self, item: _Item) -> None:
        _channel(self.channels, self.context, item).log(item.payload, log_time=item.time_ns)

    def close(self) -> None:
        self.server.stop()


class _File:
    """One open MCAP file: its Foxglove context, writer and channels."""

    def __init__(self, path: Path, chunk_bytes: int, compression: str = "zstd"):
        import foxglove
        from foxglove.mcap import MCAPWriteOptions

        self.path = path
        self.raw = _CountingFile(path)
        self.context = foxglove.Context()
        if compression == "zstd":
            options = MCAPWriteOptions(chunk_size=chunk_bytes)
        else:
            options = MCAPWriteOptions(chunk_size=chunk_bytes, compression=None)
        self.writer = foxglove.open_mcap(self.raw, context=self.context, writer_options=options)
        self.channels: dict[str, object] = {}
        self.opened = time.monotonic()
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.messages = 0

    def write(self, item: _Item) -> None:
        _channel(self.channels, self.context, item).log(item.payload, log_time=item.time_ns)
        self.first_ns = item.time_ns if self.first_ns is None else self.first_ns
        self.last_ns = item.time_ns
        self.messages += 1
        if self.raw.error is not None:
            raise self.raw.error

    def close(self) -> None:
        self.writer.close()
        self.raw.close()
        if self.raw.error is not None:
            raise self.raw.error


class SessionRecorder:
    """The session's record in `folder`: numbered MCAP files and their manifest."""

    def __init__(
        self,
        folder: Path,
        session: dict,
        settings: RecordingSettings | None = None,
        on_error=None,
        live: LiveView | None = None,
        key: bytes | None = None,
    ):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        self.settings = settings or RecordingSettings()
        self.on_error = on_error
        self.live = live
        self.stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        self.manifest = Manifest(self.folder, {"started": time.time(), **session}, key=key)
        self.error: str | None = None
        self.dropped = 0
        self.written = 0
        self.bytes = 0
        self.files = 0
        self.keyframe_wanted = threading.Event()
        self.keyframe_wanted.set()  # the first file starts at a keyframe
        self._sticky: dict[str, _Item] = {}  # topic -> the latest message every file repeats
        self._q: queue.Queue = queue.Queue(maxsize=self.settings.queue_size)
        self._file: _File | None = None
        self._last_ns = 0
        self._due_since: float | None = None
        self._space_checked = -1e9
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    # -- what callers hand over (any thread; never blocks, never raises) -------------
    def video(self, topic: str, time_ns: int, data: bytes, keyframe: bool, frame_id: str = "stereo") -> None:
        """An access unit; the message around it is made on the writer's thread."""
        self._put(_Item("video", topic, time_ns, (frame_id, data), keyframe))

    def later(self, time_ns: int, make) -> None:
        """`make()` on the writer's thread returns [(kind, topic, payload), ...] to write at
        `time_ns`: a caller on a hot path hands over its raw data and nothing more."""
        self._put(_Item("later", "", time_ns, make))

    def calibration(self, topic: str, time_ns: int, message) -> None:
        """A `foxglove.messages.CameraCalibration`; repeated at the top of every file."""
        self._put(_Item("calibration", topic, time_ns, message), sticky=True)

    def pose(self, topic: str, time_ns: int, message) -> None:
        self._put(_Item("pose", topic, time_ns, message))

    def transform(self, topic: str, time_ns: int, message) -> None:
        self._put(_Item("transform", topic, time_ns, message))

    def json(self, topic: str, time_ns: int, payload: dict, sticky: bool = False) -> None:
        self._put(_Item("json", topic, time_ns, payload), sticky=sticky)

    def log(self, time_ns: int, message) -> None:
        self._put(_Item("log", "/log", time_ns, message))

    def _put(self, item: _Item, sticky: bool = False) -> None:
        if self.error is not None:
            return
        if sticky:
            self._sticky[item.topic] = item
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def status(self) -> dict:
        return {
            "folder": str(self.folder),
            "files": self.files,
            "bytes": self.bytes + (self._file.raw.bytes if self._file else 0),
            "messages": self.written,
            "dropped": self.dropped,
            "error": self.error,
        }

    def close(self, **session) -> None:
        """Write what is queued, close the file, and add `session` fields to the manifest."""
        self._q.put(None)
        self._thread.join(timeout=30)
        if self.live is not None:
            self.live.close()
        if session and self.error is None:
            self.manifest.update_session(ended=time.time(), **session)

    # -- the writer thread -----------------------------------------------------------
    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                break
            if self.error is not None:
                continue
            try:
                for one in self._expand(item):
                    self._write(one)
            except Exception as e:
                self._fail(e)
        if self.error is None:
            try:
                self._close_file()
            except Exception as e:
                self._fail(e)

    @staticmethod
    def _expand(item: _Item) -> list[_Item]:
        if item.kind == "later":
            return [_Item(kind, topic, item.time_ns, payload) for kind, topic, payload in item.payload()]
        if item.kind == "video" and isinstance(item.payload, tuple):
            from foxglove.messages import CompressedVideo

            frame_id, data = item.payload
            msg = CompressedVideo(timestamp=_stamp(item.time_ns), frame_id=frame_id, data=bytes(data), format="h264")
            return [dataclasses.replace(item, payload=msg)]
        return [item]

    def _check_space(self) -> None:
        """Once a second: a disk about to fill stops the recording with a message, before
        a write fails halfway (the files so far stay whole and listed)."""
        now = time.monotonic()
        if now - self._space_checked < 1.0:
            return
        self._space_checked = now
        free, floor = shutil.disk_usage(self.folder).free, self.settings.min_free_bytes
        if free < floor:
            raise OSError(
                errno.ENOSPC, f"{free // 2**20} MB left on the record's disk (it stops below {floor // 2**20} MB)"
            )

    def _write(self, item: _Item) -> None:
        self._check_space()
        video = item.kind == "video"
        if self._file is not None and self._rotation_due():
            waited = time.monotonic() - (self._due_since or time.monotonic())
            if (video and item.keyframe) or waited > self.settings.keyframe_wait:
                self._close_file()
        if self._file is None:
            if video and not item.keyframe:
                self.keyframe_wanted.set()
                return  # a file starts at a keyframe: this delta frame could not be decoded
            self._open_file(item.time_ns)
        # Log times never go back within a file, whatever order the threads handed over.
        item.time_ns = max(item.time_ns, self._last_ns)
        self._last_ns = item.time_ns
        self._file.write(item)
        self.written += 1
        if self.live is not None:
            try:
                self.live.write(item)
            except Exception:
                log.exception("the live view failed; it stops, the recording goes on")
                self.live = None

    def _rotation_due(self) -> bool:
        f, s = self._file, self.settings
        due = f.raw.bytes >= s.max_bytes or time.monotonic() - f.opened >= s.max_seconds
        if due and self._due_since is None:
            self._due_since = time.monotonic()
            self.keyframe_wanted.set()
        return due

    def _open_file(self, time_ns: int) -> None:
        self._file = _File(
            self.folder / f"{self.stamp}-{self.files:03d}.mcap", self.settings.chunk_bytes, self.settings.compression
        )
        self._due_since = None
        for sticky in list(self._sticky.values()):  # what each file needs to be read alone
            self._file.write(dataclasses.replace(sticky, time_ns=max(time_ns, self._last_ns)))

    def _close_file(self) -> None:
        f, self._file = self._file, None
        if f is None:
            return
        f.close()
        self.manifest.add(f.path, f.first_ns, f.last_ns, f.messages)
        self.files += 1
        self.bytes += f.raw.bytes

    def _fail(self, e: Exception) -> None:
        self.error = f"recording stopped: {type(e).__name__}: {e}"
        log.error("%s (control and video go on)", self.error)
        f, self._file = self._file, None
        if f is not None:
            try:
                f.raw.close()
            except Exception:
                pass
        if self.on_error is not None:
            try:
                self.on_error(self.error)
            except Exception:
                log.exception("recording: telling the operator failed")


def _stamp(time_ns: int):
    from foxglove.messages import Timestamp

    return Timestamp(sec=time_ns // 1_000_000_000, nsec=time_ns % 1_000_000_000)
