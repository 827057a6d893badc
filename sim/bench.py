"""`teleop bench sim`: physics rate and jitter, and the stereo camera's frame time."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from teleop_core.figures import figure
from teleop_core.stats import percentiles


def run(
    quick: bool = False, out_dir: Path | None = None, eye_size: int = 960, face_size: int = 480, fps: float = 30.0
) -> dict:
    from tqdm import tqdm

    from sim.camera import SimStereoCamera
    from sim.model import CameraRigConfig
    from sim.robot import SimRobot
    from teleop_hardware import description as desc

    seconds = 4.0 if quick else 20.0
    offline_frames = 10 if quick else 40
    rig = CameraRigConfig(face_size=face_size)
    robot = SimRobot(rig=rig, arm_q=desc.ARM_READY, keep_periods=int(seconds * 600))
    camera = SimStereoCamera(robot, eye_size=eye_size, fps=fps)
    from sim.stereo_camera import matched_face_size

    # The faces rendered: as fine as the lens samples them, at most `face_size`.
    faces = matched_face_size(eye_size, rig.fov_deg, face_size)
    results: dict[str, float] = {"eye_size": eye_size, "face_size": faces, "target_fps": fps}

    # 1. The camera alone: render + remap per frame.
    render, remap = [], []
    for _ in tqdm(range(offline_frames + 2), desc="camera alone", unit="frame"):
        timing = camera.capture().timing
        render.append(timing["render_ms"])
        remap.append(timing["remap_ms"])
    render, remap = render[2:], remap[2:]
    total = np.add(render, remap)
    for name, vals in (("camera_render_ms", render), ("camera_remap_ms", remap), ("camera_frame_ms", total)):
        for k, v in percentiles(vals, (50, 95)).items():
            results[f"{name}_{k}"] = v
    results["camera_alone_fps"] = 1000.0 / float(np.mean(total))
    camera.stop()

    # 2. Physics in real time with the camera thread running beside it.
    frames_seen = []
    camera.add_listener(lambda f: frames_seen.append((time.perf_counter(), f.frame_number)))
    robot.command_base(0.3, 0.0, 0.2, timeout=seconds + 1)
    wall0, sim0 = time.perf_counter(), robot.state().time
    robot.start()
    camera.start()
    for _ in tqdm(range(int(seconds * 10)), desc="real time", unit="tick", unit_scale=0.1):
        time.sleep(0.1)
    wall = time.perf_counter() - wall0
    sim_elapsed = robot.state().time - sim0
    stats = robot.physics_stats
    periods = np.asarray(robot._physics.periods[10:]) * 1e3
    camera.stop()
    robot.close()
    results.update(
        {
            "physics_rate_hz": stats.ticks / wall,
            "physics_target_hz": 1.0 / robot.model.opt.timestep,
            "physics_realtime_factor": sim_elapsed / wall,
            "physics_late_ticks": stats.late_ticks,
            "physics_resyncs": stats.resyncs,
            "physics_max_lateness_ms": stats.max_lateness * 1e3,
        }
    )
    for k, v in percentiles(np.abs(periods - 1e3 * robot.model.opt.timestep), (50, 95, 99)).items():
        results[f"physics_jitter_ms_{k}"] = v
    if len(frames_seen) > 2:
        t = np.array([f[0] for f in frames_seen])
        results["camera_fps_with_physics"] = (len(t) - 1) / (t[-1] - t[0])

    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        _plot(out_dir / "sim_bench.png", periods, total, results)
    return results


def _plot(path: Path, periods_ms, frame_ms, results) -> None:

    with figure(path, 1, 2, figsize=(11, 4)) as (fig, ax):
        ax[0].hist(periods_ms, bins=80, log=True, color="#3a6ea5")
        ax[0].set_xlabel("physics tick period (ms)")
        ax[0].set_ylabel("ticks")
        ax[0].set_title(f"physics {results['physics_rate_hz']:.0f} Hz (target {results['physics_target_hz']:.0f})")
        ax[1].hist(frame_ms, bins=30, color="#c77c1e")
        ax[1].set_xlabel("stereo frame time, render + remap (ms)")
        ax[1].set_title(f"camera {results['eye_size']:.0f}px/eye, faces {results['face_size']:.0f}px")
