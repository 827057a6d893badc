"""A run's raw timings to its figures: glass-to-glass and its stages, control,
motion-to-photon, pedal, data channel, audio, the link's freezes and holds."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from teleop_benchmarks.latency.processes import TestNetwork
from teleop_benchmarks.latency.spec import SHARP_SSIM, RunSpec
from teleop_core.stats import percentiles


def _ms(values) -> dict:
    v = [x for x in values if x is not None and np.isfinite(x)]
    out = percentiles(v)
    out["n"] = len(v)
    return out


def _spread(values) -> dict:
    """The median and the worst twentieth of a quality figure (higher is better)."""
    v = np.asarray(values, float)
    return {"p50": float(np.percentile(v, 50)), "p5": float(np.percentile(v, 5)), "n": int(v.size)}


def _frame_figures(spec: RunSpec, ok: list[dict]) -> dict:
    """Glass-to-glass and its stages, from the frames that were presented."""

    def d(a, b):
        return [(r[b] - r[a]) * 1e3 if r.get(a) is not None and r.get(b) is not None else None for r in ok]

    stages = {
        "render": [r["render_ms"] for r in ok],
        "remap": [r["remap_ms"] for r in ok],
        "convert": d("rendered", "converted"),
        "queue": d("converted", "encode_start"),
        "encode": d("encode_start", "encode_end"),
    }
    if spec.client == "browser":
        # Chromium's receiveTime is not on the page's clock, so network and jitter buffer
        # are one stage: encoded -> handed to the compositor, less the decode time.
        stages["network_jitter_buffer"] = [
            (r["presentation"] - r["encode_end"] - (r["processing"] or 0.0)) * 1e3
            if r["presentation"] and r["encode_end"]
            else None
            for r in ok
        ]
        stages["decode"] = [r["processing"] * 1e3 if r["processing"] is not None else None for r in ok]
        stages["present"] = d("presentation", "presented")
    else:
        stages["network_decode"] = d("encode_end", "presented")
    return {
        "spec": asdict(spec),
        "name": spec.name,
        "glass_to_glass_ms": _ms(d("capture", "presented")),
        "frame_ready_to_photon_ms": _ms(d("rendered", "presented")),
        "stages_ms": {k: _ms(v) for k, v in stages.items()},
    }


def _control_figures(spec: RunSpec, raw: dict) -> dict:
    """Control: created at the client -> arrived -> commanded -> applied at a physics step."""
    applied = np.array(raw["arm_applied"]) if raw["arm_applied"] else np.zeros((0, 2))
    created_arrived, arrived_cmd, arrived_applied, created_cmd = [], [], [], []
    # The in-process sim's arm from the control process: a command is in the actuators at
    # the first physics step that took it from the sim's inbox after it was sent.
    inbox = spec.robot == "sim" and spec.control_process
    for created, arrived, commanded in raw["control"]:
        created_arrived.append((arrived - created) * 1e3)
        created_cmd.append((commanded - created) * 1e3)  # the client's clock is this machine's
        arrived_cmd.append((commanded - arrived) * 1e3)
        if len(applied) and inbox:
            j = int(np.searchsorted(applied[:, 1], commanded, side="left"))
            if j < len(applied) and applied[j, 1] - commanded < 0.05:
                arrived_applied.append((applied[j, 1] - arrived) * 1e3)
        elif len(applied):
            k = np.searchsorted(applied[:, 0], commanded, side="right") - 1
            if k >= 0 and commanded - applied[k, 0] < 0.005:
                arrived_applied.append((applied[k, 1] - arrived) * 1e3)
    out = {
        "created_to_arrived": _ms(created_arrived),
        "arrived_to_commanded": _ms(arrived_cmd),
        "arrived_to_applied": _ms(arrived_applied),
        "created_to_commanded": _ms(created_cmd),
    }
    if spec.robot == "spot":
        # Over the Spot API "applied" is the robot accepting the trajectory (the RPC's
        # answer); the sim also says when each one arrived.
        received = np.array(sorted(raw.get("spot_api_arm_received", [])))
        to_received = []
        for asked, accepted in applied:
            k = int(np.searchsorted(received, asked))
            if k < len(received) and received[k] <= accepted:
                to_received.append((received[k] - asked) * 1e3)
        out["commanded_to_spot_api_received"] = _ms(to_received)
        # Each arm command the robot got <- the newest sample commanded before it (from the
        # server's loop, or with --control-process from the process's own client).
        out.update(_to_robot_received(raw, list(received)))
    if spec.robot == "ros2":
        # The base over DDS: each pedal frame's base command -> the first cmd_vel the robot
        # got after it (the backend sends a changed velocity at once, else at 20 Hz).
        got = np.array(sorted(r[3] for r in raw.get("ros2_cmd_vel", [])))  # monotonic, as pedal_used
        delays = []
        for _, used in raw.get("pedal_used", []):
            k = int(np.searchsorted(got, used))
            if k < len(got) and got[k] - used < 1.0:
                delays.append((got[k] - used) * 1e3)
        out["base_commanded_to_robot_received"] = _ms(delays)
        # The arm over DDS: each trajectory the robot's controller took -> the newest
        # controller sample commanded before it (a trajectory goes only when the target
        # changes, at most 100 Hz: an arm at rest sends none, and is not counted).
        out.update(_to_robot_received(raw, [taken for taken, _ in raw.get("ros2_trajectories", [])]))
    return out


def _to_robot_received(raw: dict, taken_at: list[float]) -> dict:
    """Each arm command the robot took (wall times, as the sim's) <- the newest controller
    sample commanded before it: from its command and from its arrival at the server; and,
    with --control-process, the server's own part (arrived -> in shared memory)."""
    timed = sorted((c, a) for _, a, c in raw["control"])  # (commanded, arrived), wall
    commanded = np.array([c for c, _ in timed])
    arm, arm_from_arrival = [], []
    for taken in taken_at:
        k = int(np.searchsorted(commanded, taken)) - 1
        if k >= 0 and taken - commanded[k] < 0.5:
            arm.append((taken - commanded[k]) * 1e3)
            arm_from_arrival.append((taken - timed[k][1]) * 1e3)
    offered = raw.get("control_offered", [])
    return {
        "arm_commanded_to_robot_received": _ms(arm),
        "arm_arrived_to_robot_received": _ms(arm_from_arrival),
        "arrived_to_shared_memory": _ms([(o - a) * 1e3 for a, o in offered if o is not None]),
    }


def _motion_figures(spec: RunSpec, raw: dict, ok: list[dict], steps_wall) -> dict:
    """Motion to photon: a controller step -> the first presented frame captured after the
    arm set off; and its parts: the sample's way to the arm and the arm's jerk-limited start
    (joint speed past 0.05 rad/s), waiting for the next camera frame, that frame's glass-to-glass."""
    onsets = sorted(raw["arm_onsets"])
    mtp, to_moving, to_capture, to_photon = [], [], [], []
    by_capture = sorted(ok, key=lambda r: r["capture"])
    caps = np.array([r["capture"] for r in by_capture])
    for ts in steps_wall:
        later = [o for o in onsets if ts < o < ts + 1.0]
        if not later:
            continue
        to_moving.append((later[0] - ts) * 1e3)
        k = int(np.searchsorted(caps, later[0]))
        # Neither the test pattern nor a recorded clip shows the arm as it moves now.
        if k < len(by_capture) and spec.robot == "sim" and spec.camera == "sim":
            frame = by_capture[k]
            mtp.append((frame["presented"] - ts) * 1e3)
            to_capture.append((frame["capture"] - later[0]) * 1e3)
            to_photon.append((frame["presented"] - frame["capture"]) * 1e3)
    return {
        "motion_to_photon_ms": _ms(mtp),
        "motion_to_photon_stages_ms": {
            "step_to_arm_moving": _ms(to_moving),
            "arm_moving_to_next_capture": _ms(to_capture),
            "capture_to_photon": _ms(to_photon),
        },
    }


def _ghost_figures(client: dict, steps_wall, seconds: float) -> dict:
    """Motion to ghost: the same controller steps -> the page's XR frame that drew the
    ghost there (the page's own frame timestamps; one machine, one clock)."""
    seen = sorted((g["seen"], g["drawn"], g["previous"]) for g in client["ghost_steps"] if g.get("drawn"))
    to_ghost, within_frame, next_frame = [], [], 0
    for ts in steps_wall:
        later = [g for g in seen if ts * 1e3 - 50.0 <= g[0] < ts * 1e3 + 500.0]
        if later:
            to_ghost.append(later[0][1] - ts * 1e3)
            within_frame.append(later[0][1] - later[0][0])
            next_frame += later[0][2] < ts * 1e3  # the frame before it began before the step
    return {
        "motion_to_ghost_ms": _ms(to_ghost),
        "ghost_frame_to_drawn_ms": _ms(within_frame),
        "ghost_in_next_xr_frame": [next_frame, len(to_ghost)],
        "xr_fps": client.get("xr_frames", 0) / seconds,
    }


def _still_figures(q: dict, ok: list[dict]) -> dict:
    """A still picture: how long after the first frame it is first sharp (a kept frame at
    SHARP_SSIM or better) and sharp for good (every kept frame from then on), and the label
    board's smallest legible stroke."""
    from teleop_benchmarks import readability

    captured = {r["number"]: r["capture"] for r in ok}
    first = min(captured.values()) if captured else None
    kept = [(captured[n], v) for n, v in zip(q["frames"], q["ssim"]) if n in captured]
    sharp_from = None
    for t, v in reversed(kept):
        if v < SHARP_SSIM:
            break
        sharp_from = t
    first_sharp = next((t for t, v in kept if v >= SHARP_SSIM), None)
    return {
        "first_sharp_s": None if first_sharp is None or first is None else first_sharp - first,
        "sharp_after_s": None if sharp_from is None or first is None else sharp_from - first,
        "sharp_ssim": SHARP_SSIM,
        "readability": readability.summary(q.get("readability", [])),
    }


def keyframes(raw: dict) -> int | None:
    """Keyframes the server's encoder made in the run (each a slow, large frame), by the
    link's last record; None where the run kept none."""
    links = [x for x in raw.get("links", []) if x and x.get("keyframes") is not None]
    return int(links[-1]["keyframes"]) if links else None


def analyse(spec: RunSpec, raw: dict, client: dict, steps_wall, emulator_sent: dict, cpu: dict, seconds: float) -> dict:
    cols = raw["frame_columns"]
    rows = [dict(zip(cols, r)) for r in raw["frames"]]
    ok = [r for r in rows if r["presented"] is not None]
    out = _frame_figures(spec, ok)
    out["control_ms"] = _control_figures(spec, raw)
    out["data_channel_one_way_ms"] = _ms(raw["pose_one_way_ms"])
    motion = _motion_figures(spec, raw, ok, steps_wall)
    out["motion_to_photon_ms"] = motion["motion_to_photon_ms"]
    if "ghost_steps" in client:
        out |= _ghost_figures(client, steps_wall, seconds)
    out["motion_to_photon_stages_ms"] = motion["motion_to_photon_stages_ms"]
    # Pedal: frame written to the pty -> the control loop's first base command with it.
    pedal = [
        (used - emulator_sent[seq]) * 1e3
        for seq, used in raw["pedal_used"]
        if seq in emulator_sent and 0 <= used - emulator_sent[seq] < 1.0
    ]
    out["pedal_to_base_command_ms"] = _ms(pedal)
    presented_numbers = {r["number"] for r in ok}
    out["delivered_fps"] = len(presented_numbers) / seconds
    out["camera_fps"] = raw["camera_frames_in_run"] / seconds
    out["dropped_frames"] = max(0, raw["camera_frames_in_run"] - len(presented_numbers))
    out["encoded_kbit_per_s"] = sum(r["bytes"] for r in ok) * 8 / 1e3 / seconds
    out["keyframes"] = keyframes(raw)
    out["cpu_percent"] = cpu
    out["control_tick_ms"] = _ms(raw["control_tick_ms"])
    if client.get("quality", {}).get("frames"):
        q = client["quality"]
        out["picture"] = {"psnr_db": _spread(q["psnr_db"]), "ssim": _spread(q["ssim"]), "frames": len(q["frames"])}
        if spec.scene == "still":
            out["picture"] |= _still_figures(q, ok)
    if spec.audio and client.get("audio"):
        heard_ms, sent_ms = client["audio"]["heard"], client["audio"]["sent"]
        out["mouth_to_ear_ms"] = {
            "robot_to_page": _ms(_first_after([t * 1e3 for t in raw.get("audio_bursts", [])], heard_ms)),
            "page_to_robot": _ms(_first_after(sent_ms, [t * 1e3 for t in raw.get("voice_onsets", [])])),
        }
    return out


def _first_after(sent: list, heard: list, within_ms: float = 800.0) -> list:
    """For each sound sent, how long until it was first heard (ms); unheard ones left out."""
    heard = sorted(heard)
    out = []
    for t in sent:
        k = int(np.searchsorted(heard, t))
        if k < len(heard) and heard[k] - t < within_ms:
            out.append(heard[k] - t)
    return out


FREEZE_S = 0.2  # a gap between shown frames this long is a freeze


def network_figures(raw: dict, network: TestNetwork, link: dict, start: float, wall: float) -> dict:
    """Freezes, false holds and what the link did, for a run over the test network."""
    cols = raw["frame_columns"]
    shown = sorted(r[cols.index("presented")] for r in raw["frames"] if r[cols.index("presented")] is not None)
    if shown and start + wall > shown[-1]:
        shown.append(start + wall)  # a picture frozen until the run's end is a freeze too
    gaps = np.diff(shown) if len(shown) > 1 else np.zeros(0)
    freezes = gaps[gaps > FREEZE_S]
    outage = None
    if network.outage_at is not None:
        outage = (network.outage_at, network.outage_at + network.profile.outage_s)
    lost = [t for t, kind in raw.get("link_events", []) if kind == "operator_lost" and t >= start]
    # A hold during an outage (or within a second after it, the link's backlog) is real;
    # any other is false: the heartbeat rule stopped the robot on jitter or a loss burst.
    real = [t for t in lost if outage and outage[0] <= t <= outage[1] + 1.0]
    links = [x for x in raw.get("links", []) if x]
    return {
        "profile": network.profile.name,
        "summary": network.profile.summary,
        "freezes": int(len(freezes)),
        "longest_freeze_ms": float(gaps.max() * 1e3) if len(gaps) else None,
        "false_holds": len(lost) - len(real),
        "outage_holds": len(real),
        "hold_after_outage_ms": (real[0] - outage[0]) * 1e3 if real and outage else None,
        "link": link,
        "adaptation": links[-1] if links else None,
        "frame_gaps_s": [[t, float(g)] for t, g in zip(shown[1:], gaps)],
        "outage": outage,
    }
