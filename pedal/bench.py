"""`teleop bench pedal`: frame -> body velocity latency through a real pty, and the
parser's throughput on a stream with garbage in it."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from teleop_core.figures import figure
from teleop_core.stats import percentiles


def run(quick: bool = False, out_dir: Path | None = None) -> dict:
    from tqdm import tqdm

    from pedal.emulator import PROFILES, PedalEmulator
    from pedal.mapping import Calibration, MappingConfig, sample_to_velocity
    from pedal.protocol import FrameParser, PedalSample, encode_sample
    from pedal.reader import PedalReader

    seconds = 3.0 if quick else 15.0
    cal, cfg = Calibration.default(), MappingConfig()
    latencies = []

    emu = PedalEmulator(
        PROFILES["sweep"], rate_hz=200.0, link=Path(tempfile.gettempdir()) / f"teleop-pedal-bench-{os.getpid()}"
    )

    def on_sample(s, received):
        sample_to_velocity(s, 0.0, cal, cfg)
        sent = emu.sent_at.pop(s.seq, None)
        if sent is not None:
            latencies.append((time.monotonic() - sent) * 1e3)

    reader = PedalReader(emu.path, on_sample=on_sample).start()
    reader.connected.wait(3.0)
    emu.start()
    for _ in tqdm(range(int(seconds * 10)), desc="pty latency", unit="tick", unit_scale=0.1):
        time.sleep(0.1)
    emu.close()
    reader.stop()

    # Parser throughput: valid frames with 10 % garbage between them.
    rng = np.random.default_rng(1)
    chunks = []
    for i in range(20000 if quick else 100000):
        chunks.append(encode_sample(PedalSample(i & 0xFFFF, 20000, 20000, 0, 3)))
        if i % 10 == 0:
            chunks.append(rng.integers(0, 256, 13, dtype=np.uint8).tobytes())
    stream = b"".join(chunks)
    parser = FrameParser()
    t0 = time.perf_counter()
    for k in range(0, len(stream), 4096):
        parser.feed(stream[k : k + 4096])
    dt = time.perf_counter() - t0

    res: dict[str, float] = {"samples": len(latencies), "frames_bad": reader.stats.bad_frames}
    for k, v in percentiles(latencies, (50, 95, 99)).items():
        res[f"frame_to_velocity_ms_{k}"] = v
    res["parser_frames_per_s"] = parser.frames / dt
    res["parser_mb_per_s"] = len(stream) / dt / 1e6
    if out_dir is not None and latencies:
        with figure(out_dir / "pedal_bench.png", figsize=(7, 3.5)) as (fig, ax):
            ax.hist(latencies, bins=60, color="#3a6ea5")
            ax.set_xlabel("pedal frame written -> body velocity (ms)")
            ax.set_ylabel("frames")
            ax.set_title(f"p50 {res['frame_to_velocity_ms_p50']:.2f} ms, p99 {res['frame_to_velocity_ms_p99']:.2f} ms")
    return res
