"""`teleop replay RECORD`: the mission's report page rebuilt from a recording alone.

What the record holds gives the report's figures: the authority timeline (who commanded
when, the requests and the answers, e-stops and link losses), the time under each level,
the distance driven, the hazards the S-graph holds and their status, the graph's size.
What only the rehearsal's ground truth knew (whether a bottle lies in the box) is not in
a robot's record and is not claimed. `--export left|right` writes one eye's video as
MP4 for people without the Foxglove app.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

TRAIL_PERIOD = 0.2  # s between the path's points, as the mission's own trail


def _files(record: Path) -> list[Path]:
    return _verified_files(record)[0]


def _verified_files(record: Path) -> tuple[list[Path], list[str]]:
    """The files to read, verified first, and what was skipped and why: of a record with
    a manifest only the listed files that verify, in its order (a recovered file stands
    for the unfinished one it came from); never a file the manifest does not vouch for."""
    from teleop_recording.manifest import MANIFEST, verify
    from teleop_recording.recover import PLAIN_NAME

    record = Path(record)
    if record.is_file():
        return [record], []
    if (record / MANIFEST).exists():
        problems = verify(record)
        bad = {p.split(":", 1)[0].strip("'") for p in problems}
        entries = json.loads((record / MANIFEST).read_text()).get("files", [])
        files = [
            record / e["name"] for e in entries if PLAIN_NAME.match(str(e.get("name", ""))) and e["name"] not in bad
        ]
        skipped = [f"skipped {p}" for p in problems]
    else:
        files = sorted(record.glob("*.mcap"))
        skipped = [f"{record}: no manifest, so its files are read unverified"] if files else []
    if not files:
        raise ValueError(f"no readable MCAP files in {record}" + (f" ({'; '.join(skipped)})" if skipped else ""))
    return files, skipped


def _json_messages(files: list[Path], topics: set[str]):
    from mcap.reader import make_reader

    for path in files:
        with open(path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(topics=list(topics)):
                yield channel.topic, message.log_time / 1e9, json.loads(message.data)


def rebuild(record: Path) -> dict:
    """The report's figures from the record (a folder of MCAP files, or one file)."""
    from teleop_rehearsals.report import safety_and_link_holds, time_per_level

    files, skipped = _verified_files(record)
    authority, poses, graph, start, end, last_pose_t = [], [], None, None, None, -1.0
    for topic, t, msg in _json_messages(files, {"/authority", "/robot/state", "/sgraph"}):
        start = t if start is None else min(start, t)
        end = t if end is None else max(end, t)
        if topic == "/authority" and msg["accepted"]:
            authority.append({"kind": "authority", "time": t, **msg})
        elif topic == "/robot/state" and t - last_pose_t >= TRAIL_PERIOD:
            poses.append(msg["base_pose"][:2])
            last_pose_t = t
        elif topic == "/sgraph":
            graph = msg
    if start is None:
        raise ValueError(f"{record}: nothing recorded")
    trail = np.array(poses) if poses else np.zeros((0, 2))
    distance = float(np.sum(np.linalg.norm(np.diff(trail, axis=0), axis=1))) if len(trail) > 1 else 0.0
    handovers = [
        {k: e[k] for k in ("event", "source", "reason", "commander", "level")} | {"time": e["time"] - start}
        for e in authority
    ]
    manifest_path = (record if Path(record).is_dir() else Path(record).parent) / "manifest.json"
    session = json.loads(manifest_path.read_text())["session"] if manifest_path.exists() else {}
    safety, holds = safety_and_link_holds(handovers, long_loss_after=4.0)
    hazards = (graph or {}).get("hazards", {})
    return {
        "mission": "replay",
        "record": str(record),
        "skipped": skipped,
        "session": session,
        "duration_s": end - start,
        "faults_injected": [],
        "grasp_attempts": {},
        "fault_results": {},
        "hazards_found": hazards,
        "bottles_in_box": {},
        "handovers": handovers,
        "safety_events": safety,
        "link_holds": holds,
        "commander_conflicts": 0 if all(h["commander"] in ("operator", "autonomy", "nobody") for h in handovers) else 1,
        "distance_driven_m": distance,
        "time_per_level_s": time_per_level(authority, end),
        "graph": {k: (graph or {}).get(k, 0) for k in ("places", "objects", "frontiers", "edges")},
        "latency": {"glass_to_glass_ms": None},
        "trail": trail.tolist(),
    }


def export_eye(record: Path, out: Path, eye: str = "left") -> int:
    """One eye of the recorded stereo video as MP4 (H.264); returns the frames written."""
    import av
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    factory = DecoderFactory()
    decoder = av.CodecContext.create("h264", "r")
    container = stream = None
    frames = 0
    try:
        for path in _files(record):
            with open(path, "rb") as f:
                for schema, channel, message in make_reader(f).iter_messages(topics=["/video/stereo"]):
                    video = factory.decoder_for(channel.message_encoding, schema)(message.data)
                    for picture in decoder.decode(av.Packet(video.data)):
                        rgb = picture.to_ndarray(format="rgb24")
                        half = rgb.shape[1] // 2
                        image = np.ascontiguousarray(rgb[:, :half] if eye == "left" else rgb[:, half:])
                        if container is None:
                            container = av.open(str(out), "w")
                            stream = container.add_stream("libx264", rate=30)
                            stream.width, stream.height = image.shape[1], image.shape[0]
                            stream.pix_fmt = "yuv420p"
                        frame = av.VideoFrame.from_ndarray(image, format="rgb24")
                        frame.pts = frames  # the stream's 30 fps
                        for packet in stream.encode(frame):
                            container.mux(packet)
                        frames += 1
        if container is not None:
            for packet in stream.encode(None):
                container.mux(packet)
    finally:
        if container is not None:
            container.close()
    return frames


def replay(record: Path, out_dir: Path, export: str | None = None) -> dict:
    """Rebuild the report (report.json, report.html, a map of the path) into `out_dir`."""
    from teleop_rehearsals.report import write_html

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = rebuild(record)
    _draw_trail(report["trail"], report["hazards_found"], out_dir / "map.png")
    (out_dir / "report.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    write_html(report, out_dir)
    if export:
        report["exported_frames"] = export_eye(record, out_dir / f"{export}_eye.mp4", export)
    return report


def _draw_trail(trail, hazards: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    if trail:
        xy = np.array(trail)
        ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:blue", lw=1.5, label="the robot's path")
    for name, h in hazards.items():
        x, y = h["position"][:2]
        ax.plot(x, y, "o", color="tab:red")
        ax.annotate(f"{name} ({h['status']})", (x, y), fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Replayed from the record")
    ax.legend(loc="upper right", fontsize=8)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
