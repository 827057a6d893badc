"""`teleop bench record`: what the mission record costs its callers and the machine.

A session at the server's own rates, in real time: 30 access units a second (H.264
sized like the 1920 x 960 stream's, a keyframe every 10 s), 60 pose messages a
second (head and two controllers, through the same conversion the server uses), and
the 20 Hz robot state, command and transform. Measured: how long a caller's hand-over
takes (the only cost on the control and video paths, p50/p95/p99), the recorder's CPU
share of one core, bytes per minute, messages dropped. A control-like thread ticking at
500 Hz beside it shows the lateness it sees, with the record and without.
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from teleop_core.figures import figure
from teleop_core.stats import percentiles
from teleop_recording.session import RecordingSettings, SessionRecorder


def _tick_lateness(stop: threading.Event, out: list) -> None:
    period, next_t = 0.002, time.perf_counter()
    while not stop.is_set():
        next_t += period
        delay = next_t - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        out.append(max(0.0, time.perf_counter() - next_t) * 1e3)


def _session(seconds: float, record: bool, progress=None) -> dict:
    from teleop_server.messages import HandInput, Pose, PoseMessage
    from teleop_server.mission_record import _operator_messages

    folder = Path(tempfile.mkdtemp(prefix="teleop-bench-record-"))
    rec = SessionRecorder(folder, {"bench": True}, RecordingSettings()) if record else None
    rng = np.random.default_rng(0)
    delta = b"\x00\x00\x00\x01\x41" + rng.integers(0, 255, 20_000, dtype=np.uint8).tobytes()
    key = b"\x00\x00\x00\x01\x67\x00\x00\x00\x01\x68\x00\x00\x00\x01\x65" + os.urandom(90_000)
    hand = HandInput(Pose((0.2, 1.2, -0.4), (0.0, 0.0, 0.0, 1.0)), 1.0, 0.2, (False,) * 6, (0.0,) * 4)
    pose = PoseMessage(0, 0.0, "xr", Pose((0.0, 1.6, 0.0), (0.0, 0.0, 0.0, 1.0)), {"left": hand, "right": hand})
    state = {"base_pose": [1.0, 2.0, 0.3], "arm_q": [0.1] * 6, "arm_dq": [0.0] * 6, "gripper": 0.4}
    puts, lateness, stop = [], [], threading.Event()
    ticker = threading.Thread(target=_tick_lateness, args=(stop, lateness), daemon=True)
    ticker.start()
    cpu0, t0 = time.thread_time(), time.time()
    proc0 = time.process_time()
    i = 0
    while time.time() - t0 < seconds:
        t = time.time_ns()
        if rec is not None:
            a = time.perf_counter()
            rec.later(t, lambda t=t: _operator_messages(t, "bench", pose))
            if i % 2 == 0:
                rec.video("/video/stereo", t, key if i % 600 == 0 else delta, i % 600 == 0)
            if i % 3 == 0:
                rec.json("/robot/state", t, state)
                rec.json("/robot/command", t, state)
            puts.append((time.perf_counter() - a) * 1e6)
        i += 1
        if progress is not None and i % 60 == 0:
            progress(time.time() - t0)
        time.sleep(1 / 60)
    wall = time.time() - t0
    status = rec.status() if rec is not None else {}
    if rec is not None:
        rec.close()
        status = rec.status()
    stop.set()
    ticker.join()
    other = (time.process_time() - proc0) - (time.thread_time() - cpu0)  # the recorder's and the ticker's
    written = sum(p.stat().st_size for p in folder.glob("*.mcap"))
    return {
        "hand_over_us": percentiles(puts),
        "tick_lateness_ms": percentiles(lateness),
        "cpu_percent_beside_the_caller": 100.0 * other / wall,
        "bytes_per_min": 60.0 * written / wall,
        "dropped": status.get("dropped", 0),
        "messages": status.get("messages", 0),
    }


def run(quick: bool = False, out_dir: Path | None = None) -> dict:
    from tqdm import tqdm

    seconds = 5.0 if quick else 30.0
    results = {}
    for record in (False, True):
        name = "recording" if record else "not recording"
        with tqdm(total=int(seconds), desc=name, unit="s", mininterval=1.0) as bar:
            results[name] = _session(seconds, record, lambda e: bar.update(int(e) - bar.n))
    on, off = results["recording"], results["not recording"]
    flat = {
        "hand_over_us_p50": on["hand_over_us"]["p50"],
        "hand_over_us_p95": on["hand_over_us"]["p95"],
        "hand_over_us_p99": on["hand_over_us"]["p99"],
        "tick_lateness_ms_p99_recording": on["tick_lateness_ms"]["p99"],
        "tick_lateness_ms_p99_not_recording": off["tick_lateness_ms"]["p99"],
        "cpu_percent_recording": on["cpu_percent_beside_the_caller"],
        "cpu_percent_not_recording": off["cpu_percent_beside_the_caller"],
        "bytes_per_min": on["bytes_per_min"],
        "messages": on["messages"],
        "dropped": on["dropped"],
    }
    if out_dir is not None:
        _plot(results, Path(out_dir))
    return flat


def _plot(results: dict, out_dir: Path) -> None:
    with figure(out_dir / "record_tick_lateness.png", figsize=(6, 3.5), dpi=100) as (fig, ax):
        names = list(results)
        p = [[results[n]["tick_lateness_ms"][k] for k in ("p50", "p95", "p99")] for n in names]
        x = np.arange(3)
        for j, n in enumerate(names):
            ax.bar(x + 0.38 * j, p[j], width=0.38, label=n)
        ax.set_xticks(x + 0.19, ["p50", "p95", "p99"])
        ax.set_ylabel("500 Hz tick lateness (ms)")
        ax.set_title("A control-like loop beside the recorder")
        ax.legend()
