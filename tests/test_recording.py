"""The mission record: a session through the real server, written with the Foxglove SDK,
read back with the reference MCAP reader, checked by its manifest; and a disk that
fills up (a real 160 KiB tmpfs) stops the recording, not the robot or the video."""

import asyncio
import contextlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import av
import numpy as np
from helpers import local_config, until
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from teleop_clients.python_client import TeleopClient, hand
from teleop_recording.manifest import verify
from teleop_recording.session import RecordingSettings
from teleop_server.serve import ServerThread
from teleop_webrtc import frame_marker

HEAD = {"p": [0.0, 1.6, 0.0], "q": [0.0, 0.0, 0.0, 1.0]}
HAND0 = np.array([0.2, 1.2, -0.4])

EXPECTED_SCHEMAS = {
    "/video/stereo": "foxglove.CompressedVideo",
    "/camera/left/calibration": "foxglove.CameraCalibration",
    "/camera/right/calibration": "foxglove.CameraCalibration",
    "/tf": "foxglove.FrameTransform",
    "/operator/head": "foxglove.PoseInFrame",
    "/operator/right": "foxglove.PoseInFrame",
    "/operator/input": "teleop.operator.input",
    "/robot/state": "teleop.robot.state",
    "/robot/command": "teleop.robot.command",
    "/authority": "teleop.authority",
    "/sgraph": "teleop.sgraph",
    "/log": "foxglove.Log",
}


async def _operate(server, seconds: float) -> TeleopClient:
    c = TeleopClient(server.url, server.config.token, name="officer")
    await c.connect()
    await asyncio.wait_for(c.first_frame.wait(), 20)
    rt = server.runtime
    assert await until(lambda: rt.arbiter.holder == c.session_id, 5)
    n = int(seconds * 60)
    for i in range(n):
        grip = 0.0 if i < 20 else 1.0  # released first, then a fresh grip
        c.send_pose(right=hand(HAND0 + [0.0, 0.05 * i / n, 0.0], grip=grip), head=HEAD)
        await asyncio.sleep(1 / 60)  # a headset sends at its frame rate: the server sees a real peer's pacing
    return c


def _nal_types(data: bytes) -> set:
    return {data[i + 3] & 0x1F for i in range(len(data) - 3) if data[i : i + 3] == b"\x00\x00\x01"}


def _messages(path: Path):
    """(topic, schema name, log time, decoded message) of one file, in file order."""
    factory = DecoderFactory()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
            else:
                decoded = factory.decoder_for(channel.message_encoding, schema)(message.data)
            yield channel.topic, schema.name, message.log_time, decoded


def test_a_session_through_the_server_is_recorded_and_its_manifest_catches_tampering(tmp_path):
    from pedal.emulator import PROFILES, PedalEmulator

    emulator = PedalEmulator(PROFILES["sweep"], rate_hz=100.0, link=tmp_path / "pedal").start()
    cfg = local_config(
        record=tmp_path / "record",
        autonomy="builtin",
        start_level=None,
        inputs=[("pedal", {"port": str(tmp_path / "pedal")})],
    )
    with contextlib.closing(emulator), ServerThread(cfg) as server:
        # Small files, so that it rotates.
        server.runtime.record.recorder.settings = RecordingSettings(max_bytes=80_000, chunk_bytes=32_000)

        async def body():
            c = await _operate(server, 4.0)
            await c.close()
            return {marker for marker, _ in c.frames}

        streamed = asyncio.run(body())
        folder = server.runtime.record.folder
    files = sorted(folder.glob("*.mcap"))
    assert len(files) >= 2, "rotated by size"
    schemas, first_video, commands, operators, pedal = {}, None, [], set(), []
    for path in files:
        last, topics = 0, []
        for topic, schema, t, msg in _messages(path):
            schemas[topic] = schema
            topics.append(topic)
            assert t >= last, f"{path.name}: the log time went back on {topic}"
            last = t
            if topic == "/video/stereo":
                if first_video is None:
                    first_video = msg
                if topics.count("/video/stereo") == 1:  # the file's first frame: an IDR slice (NAL 5)
                    assert _nal_types(msg.data) & {5}, (path.name, _nal_types(msg.data))
            if topic == "/robot/command":
                commands.append(msg)
            if topic == "/operator/input":
                operators.add(msg["session"])
            if topic == "/input/pedal":
                pedal.append(msg)
        # Each file has the lens at its top and opens its video at a keyframe: it plays alone.
        assert topics.index("/camera/left/calibration") < topics.index("/video/stereo"), path.name
    for topic, name in EXPECTED_SCHEMAS.items():
        assert schemas.get(topic) == name, (topic, schemas.get(topic))
    # The foot as the pedal sent it (raw toe, heel, rotation), each new frame once.
    assert len(pedal) > 20 and len({m["seq"] for m in pedal}) == len(pedal)
    assert len({m["toe"] for m in pedal}) > 5 and len({m["heel"] for m in pedal}) > 1, pedal[:3]
    # The first access unit is a keyframe (SPS/PPS with it) that decodes alone to a
    # picture the client was streamed: its frame-number marker reads back.
    assert first_video.format == "h264" and first_video.data.startswith(b"\x00\x00\x00\x01\x67")
    codec = av.CodecContext.create("h264", "r")
    pictures = list(codec.decode(av.Packet(first_video.data))) + list(codec.decode(None))
    assert pictures, "the first recorded frame must decode by itself"
    picture = pictures[0]
    luma = picture.to_ndarray(format="yuv420p")[: picture.height]
    layout = frame_marker.MarkerLayout.for_frame(picture.height, picture.width // 2)
    marker = frame_marker.read(luma, layout)
    assert marker is not None and min(streamed) - 30 <= marker <= max(streamed), (marker, min(streamed))
    # The operator and what the robot was asked: the grip engaged the clutch.
    assert operators == {"officer"}
    assert any(cmd["engaged"] for cmd in commands) and all(cmd["commander"] for cmd in commands)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["session"]["operators"] == ["officer"] and manifest["session"]["robot"] == "sim"
    # The report rebuilt from the record alone, and the left eye as MP4.
    from teleop_rehearsals.replay import replay

    rebuilt = replay(folder, tmp_path / "replay", export="left")
    assert [h["event"] for h in rebuilt["handovers"]][:1] == ["take_over"], rebuilt["handovers"]
    assert rebuilt["session"]["operators"] == ["officer"]
    assert "Timeline of authority" in (tmp_path / "replay" / "report.html").read_text()
    with av.open(str(tmp_path / "replay" / "left_eye.mp4")) as mp4:
        exported = [f for f in mp4.decode(video=0)]
    assert len(exported) == rebuilt["exported_frames"] > 20
    assert (exported[0].width, exported[0].height) == (picture.width // 2, picture.height)
    # The manifest: intact; then one byte changed, a file removed, a file added.
    assert verify(folder) == []
    cli = [sys.executable, "-m", "teleop_server.cli", "record", "verify", str(folder)]
    assert subprocess.run(cli, capture_output=True, text=True).returncode == 0
    data = bytearray(files[1].read_bytes())
    data[len(data) // 2] ^= 0x01
    files[1].write_bytes(bytes(data))
    problems = verify(folder)
    assert problems == [f"{files[1].name}: altered (its SHA-256 differs from the manifest's)"], problems
    files[0].unlink()
    (folder / "extra.mcap").write_bytes(b"\x89MCAP0\r\n")
    problems = verify(folder)
    assert f"{files[0].name}: missing" in problems and "extra.mcap: not in the manifest (added afterwards)" in problems
    out = subprocess.run(cli, capture_output=True, text=True)
    assert out.returncode == 1 and files[0].name in out.stdout and files[1].name in out.stdout


def test_a_full_disk_stops_the_recording_with_a_message_and_nothing_else(tmp_path):
    mount = Path(tempfile.mkdtemp(prefix="teleop-full-disk-"))
    root = [] if os.geteuid() == 0 else ["sudo", "-n"]
    mounting = [*root, "mount", "-t", "tmpfs", "-o", "size=160k", "tmpfs", str(mount)]
    done = subprocess.run(mounting, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"this test mounts a 160 KiB tmpfs (root, or sudo without a password): {done.stderr}")
    try:
        cfg = local_config(record=mount)
        with ServerThread(cfg) as server:
            rt = server.runtime

            async def body():
                c = await _operate(server, 1.0)
                # The disk fills: the recording stops and says so on every page ...
                assert await until(lambda: rt.record.recorder.error is not None, 30), rt.record.recorder.status()
                # (told as it happens, or by the HUD's "REC STOPPED" to a page that came after)
                assert await until(
                    lambda: (
                        any("recording stopped" in e.get("message", "") for e in c.events_of("error"))
                        or any((e.get("recording") or {}).get("error") for e in c.events_of("telemetry"))
                    ),
                    5,
                )
                # ... and the stream and the arm go on.
                frames = len(c.frames)
                q0 = rt.robot.state().arm_q.copy()
                for i in range(120):
                    c.send_pose(right=hand(HAND0 + [0.0, 0.0, -0.08 * i / 120], grip=1.0), head=HEAD)
                    await asyncio.sleep(1 / 60)  # a headset's frame rate
                moved = float(np.abs(rt.robot.state().arm_q - q0).max())
                more = len(c.frames) - frames
                await c.close()
                return moved, more

            moved, more = asyncio.run(body())
            error = rt.record.recorder.error
        # Stopped before the disk was full (64 MB left at most), or by the full disk itself.
        assert "left on the record's disk" in error or "No space left on device" in error or "Errno 28" in error, error
        assert more > 10, "the video goes on"
        assert moved > 0.01, "the arm still follows the operator"
    finally:
        subprocess.run([*root, "umount", "-l", str(mount)], check=False)


def _websocket_texts(port: int, seconds: float) -> list[dict]:
    """The JSON (text) frames a Foxglove WebSocket server sends a new client in `seconds`:
    a plain RFC 6455 handshake with the `foxglove.sdk.v1` subprotocol, frames read raw."""
    import base64
    import os
    import socket
    import time

    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        ).encode()
    )
    data, deadline = b"", time.time() + seconds
    sock.settimeout(0.2)
    while time.time() < deadline:
        try:
            chunk = sock.recv(65536)
        except TimeoutError:
            continue
        if not chunk:
            break
        data += chunk
    sock.close()
    head, _, frames = data.partition(b"\r\n\r\n")
    assert b" 101 " in head.split(b"\r\n")[0], head
    texts, i = [], 0
    while i + 2 <= len(frames):
        opcode, n = frames[i] & 0x0F, frames[i + 1] & 0x7F
        i += 2
        if n == 126:
            n, i = int.from_bytes(frames[i : i + 2], "big"), i + 2
        elif n == 127:
            n, i = int.from_bytes(frames[i : i + 8], "big"), i + 8
        if i + n > len(frames):
            break
        if opcode == 1:
            texts.append(json.loads(frames[i : i + n]))
        i += n
    return texts


def test_the_live_view_serves_the_recording_to_the_foxglove_app_on_this_machine(tmp_path):
    from teleop_server.serve import free_port

    port = free_port()
    cfg = local_config(record=tmp_path / "record", foxglove_port=port)
    with ServerThread(cfg) as server:

        async def body():
            c = await _operate(server, 1.0)
            texts = await asyncio.get_running_loop().run_in_executor(None, _websocket_texts, port, 2.0)
            await c.close()
            return texts

        texts = asyncio.run(body())
    assert texts[0]["op"] == "serverInfo"
    advertised = {ch["topic"]: ch["schemaName"] for t in texts if t["op"] == "advertise" for ch in t["channels"]}
    for topic in ("/video/stereo", "/robot/state", "/operator/right", "/tf"):
        assert advertised.get(topic) == EXPECTED_SCHEMAS[topic], (topic, advertised)


def power_cut_copy(folder, cut) -> bool:
    """Copy the record as a power cut would leave it, at one instant; False where the
    writer closed a file and listed it during the copy (a copy takes a while, longer on a
    busy machine), which no power cut does: the caller takes it again."""
    import shutil

    before = (folder / "manifest.json").read_bytes()
    shutil.copytree(folder, cut)
    if (folder / "manifest.json").read_bytes() == before:
        return True
    shutil.rmtree(cut)
    return False


def test_a_record_cut_off_mid_session_is_told_from_tampering_recovered_and_replayed(tmp_path):
    """The folder as a kill or a power cut leaves it (copied while the server writes): the
    closed files and the manifest whole, the open file without its footer. `verify` calls
    it unfinished, not tampered; `teleop record recover` saves its readable part as an
    MCAP file the reference reader reads to the end, whose first video frame decodes;
    `replay` builds the report from what survived. An operator's name edited in the
    manifest shows."""

    cfg = local_config(record=tmp_path / "record", autonomy="builtin", start_level=None)
    cut = tmp_path / "cut"
    with ServerThread(cfg) as server:
        server.runtime.record.recorder.settings = RecordingSettings(max_bytes=120_000, chunk_bytes=16_000)

        async def body():
            c = await _operate(server, 5.0)
            folder = server.runtime.record.folder
            assert await until(lambda: len(list(folder.glob("*.mcap"))) >= 2, 10)

            def open_file_holds_chunks() -> bool:
                listed = {e["name"] for e in json.loads((folder / "manifest.json").read_text())["files"]}
                return any(p.stat().st_size > 32_000 for p in folder.glob("*.mcap") if p.name not in listed)

            for _ in range(20):  # what the disk holds if the power goes now
                assert await until(open_file_holds_chunks, 10)
                if power_cut_copy(folder, cut):
                    break
            else:
                raise AssertionError("the recorder closed a file during each of 20 copies")
            await c.close()

        asyncio.run(body())
    manifest = json.loads((cut / "manifest.json").read_text())
    listed = {e["name"] for e in manifest["files"]}
    open_files = [p for p in sorted(cut.glob("*.mcap")) if p.name not in listed]
    assert len(open_files) == 1 and listed, (listed, open_files)
    problems = verify(cut)
    assert len(problems) == 1 and "unfinished" in problems[0] and "added afterwards" not in problems[0], problems
    cli = [sys.executable, "-m", "teleop_server.cli", "record"]
    out = subprocess.run([*cli, "recover", str(cut)], capture_output=True, text=True)
    assert out.returncode == 0 and "recovered into" in out.stdout, out.stdout + out.stderr
    recovered = cut / open_files[0].name.replace(".mcap", ".recovered.mcap")
    messages = list(_messages(recovered))  # read to the end by the reference reader
    video = [m for topic, _, _, m in messages if topic == "/video/stereo"]
    assert video, [t for t, *_ in messages][:20]
    codec = av.CodecContext.create("h264", "r")
    assert list(codec.decode(av.Packet(video[0].data))) + list(codec.decode(None)), "its first frame decodes"
    assert verify(cut) == []
    out = subprocess.run([*cli, "verify", str(cut)], capture_output=True, text=True)
    assert out.returncode == 0 and "recovered" in out.stdout, out.stdout
    from teleop_rehearsals.replay import replay

    rebuilt = replay(cut, tmp_path / "replay")
    assert rebuilt["skipped"] == [] and rebuilt["handovers"], rebuilt
    # The session block is sealed: an operator's name edited is seen.
    manifest = json.loads((cut / "manifest.json").read_text())
    manifest["session"]["operators"] = ["someone else"]
    (cut / "manifest.json").write_text(json.dumps(manifest))
    assert any("seal differs" in p for p in verify(cut)), verify(cut)
    # A manifest entry that names a path outside the folder is not read.
    manifest["files"][0]["name"] = "../../etc/passwd"
    (cut / "manifest.json").write_text(json.dumps(manifest))
    assert any("not a plain file name" in p for p in verify(cut)), verify(cut)


def test_the_newest_files_deleted_with_their_entries_are_caught_by_the_key_and_the_head_a_console_kept(tmp_path):
    """Someone with the robot's disk deletes the newest file and its manifest entry and
    reseals the manifest: plain `verify` cannot tell, but the signature (a key the robot
    does not hold afterwards) and the head the console kept as the record grew both can."""
    import hashlib

    from test_console import events

    from teleop_recording.manifest import seal

    key = tmp_path / "record.key"
    key.write_bytes(os.urandom(32))
    cfg = local_config(record=tmp_path / "record", record_key=key)
    with ServerThread(cfg) as server:
        server.runtime.record.recorder.settings = RecordingSettings(max_bytes=60_000, chunk_bytes=16_000)

        async def body():
            c = await _operate(server, 4.0)
            await c.close()

        asyncio.run(body())
        folder = server.runtime.record.folder
        # A console's view of the record as it stands (its first picture, or the update after).
        kept = next(m["record"] for m in events(server, cfg.token, 3) if m.get("record"))
    manifest = json.loads((folder / "manifest.json").read_text())
    assert kept["files"] >= 2 and kept["head"] == manifest["files"][kept["files"] - 1]["chain"], kept
    secret = key.read_bytes()
    head = {"files": kept["files"], "head": kept["head"]}
    assert verify(folder, key=secret, head=head) == []
    # The newest files the console saw go, with their entries (and any after); the manifest
    # is resealed as anyone could.
    for gone in manifest["files"][kept["files"] - 1 :]:
        (folder / gone["name"]).unlink()
    manifest["files"] = manifest["files"][: kept["files"] - 1]
    manifest["seal"] = seal(manifest)
    (folder / "manifest.json").write_text(json.dumps(manifest))
    assert verify(folder) == []  # the chain alone cannot tell
    problems = verify(folder, key=secret, head=head)
    assert any("not signed with the record's key" in p for p in problems), problems
    assert any("no longer holds the head a console kept" in p for p in problems), problems
    cli = [sys.executable, "-m", "teleop_server.cli", "record", "verify", str(folder)]
    out = subprocess.run([*cli, "--head", f"{head['files']}:{head['head']}"], capture_output=True, text=True)
    assert out.returncode == 1 and "a console kept" in out.stdout, out.stdout
    assert hashlib.sha256(secret).hexdigest() not in (folder / "manifest.json").read_text()  # the key is not there


def test_a_vr180_stream_is_recorded_without_a_camera_calibration_that_would_not_describe_it(tmp_path):
    """A VR180 eye is no camera model: the record keeps the video and says the projection,
    and no `/camera/*/calibration` claims a fisheye lens the picture no longer has."""
    cfg = local_config(record=tmp_path / "record")
    cfg.video.projection = "vr180"
    with ServerThread(cfg) as server:

        async def body():
            c = await _operate(server, 2.0)
            await c.close()

        asyncio.run(body())
        folder = server.runtime.record.folder
    topics = {topic for path in sorted(folder.glob("*.mcap")) for topic, *_ in _messages(path)}
    assert "/video/stereo" in topics and not {t for t in topics if t.startswith("/camera/")}, topics
    assert json.loads((folder / "manifest.json").read_text())["session"]["projection"] == "vr180"
