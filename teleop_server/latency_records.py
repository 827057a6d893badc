"""The raw timings `/api/latency` gives the latency benchmark, gathered from the running stack.

Kept apart from the runtime: only the benchmark reads them, and their columns change
with what it measures, not with how the stack runs.
"""

from __future__ import annotations

import os


def latency_records(rt) -> dict:
    """Raw timings for the latency benchmark (wall clock seconds unless noted): frames
    per session, control, arm, pedal, links and audio, from the running stack."""
    frames = []
    for sess in rt.sessions.values():
        for row in list(sess.frame_latency):
            number, _, _, _, decoded, presented, t, received, processing, presentation = row
            frames.append(
                [
                    number,
                    t.capture,
                    t.rendered,
                    t.converted,
                    t.sent,
                    t.encode_start,
                    t.encode_end,
                    t.encoded_bytes,
                    t.render_ms,
                    t.remap_ms,
                    decoded,
                    presented,
                    received,
                    processing,
                    presentation,
                ]
            )
    arm = rt.robot.arm_timing()
    return {
        "pid": os.getpid(),
        "frame_columns": [
            "number",
            "capture",
            "rendered",
            "converted",
            "sent",
            "encode_start",
            "encode_end",
            "bytes",
            "render_ms",
            "remap_ms",
            "decoded",
            "presented",
            "received",
            "processing",
            "presentation",
        ],
        "frames": frames,
        "camera_frames": rt.frames.frames,
        "tracks": [
            {"sent": s.track.sent, "skipped": s.track.skipped, "reports_reattributed": s.track.rtp_index.corrected}
            for s in rt.sessions.values()
        ],
        "control": [[c.created, c.arrived, c.applied] for c in list(rt.control.timings)],
        "control_offered": [[c.arrived, c.offered] for c in list(rt.control.timings) if c.offered is not None],
        "arm_applied": [list(x) for x in arm.applied],
        "arm_onsets": list(arm.onsets),
        "pedal_used": [list(x) for d in rt.inputs for x in d.used()],
        "pose_one_way_ms": [v for sess in rt.sessions.values() for v in list(sess.pose_oneway)],
        "control_tick_ms": [v * 1e3 for v in list(rt.control.tick_times)],
        # When the operator was called lost and back (a bad link's false holds, an outage's real one)
        "link_events": [
            [e["time"], e["type"]] for e in list(rt.control.events) if e["type"] in ("operator_lost", "operator_back")
        ],
        "links": [s.link for s in rt.sessions.values()],
        # Mouth-to-ear: the measuring microphone's bursts, the operator's voice onsets.
        "audio_bursts": list(getattr(rt.audio.microphone, "bursts", []) if rt.audio else []),
        "voice_onsets": [t for s in rt.sessions.values() if s.voice is not None for t in s.voice.onsets],
    }
