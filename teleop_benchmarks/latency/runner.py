"""Running the plan: one run after another, each written out, then the report and plots."""

from __future__ import annotations

import asyncio
import base64
import dataclasses
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from teleop_benchmarks.latency.analyse import analyse, network_figures
from teleop_benchmarks.latency.clients import browser_client, picture_quality, python_client
from teleop_benchmarks.latency.plots import control_plot, network_plots, picture_plot, stage_plots
from teleop_benchmarks.latency.processes import Server, TestNetwork, busy_loops, cpu_seconds
from teleop_benchmarks.latency.report import report
from teleop_benchmarks.latency.spec import RunSpec, plan


def run_one(spec: RunSpec, out_dir: Path, progress_bar=None) -> dict:
    from pedal.emulator import PROFILES, PedalEmulator

    work = Path(tempfile.mkdtemp(prefix="teleop-latency-"))
    pedal = PROFILES["sweep" if spec.scene == "moving" else "neutral"]
    emu = PedalEmulator(pedal, rate_hz=100.0, link=work / "pedal").start()
    network = TestNetwork(spec.network) if spec.network else None
    try:
        server = Server(spec, str(work / "pedal"), work, network)
    except Exception:
        if network is not None:
            network.stop()
        raise
    busy = busy_loops(spec.busy)
    try:
        cpu0 = {"server": cpu_seconds(server.proc.pid), "client": cpu_seconds(os.getpid())}
        frames0 = server.get("/api/status")["video"]["frames"]
        t_start = time.time()

        def progress(elapsed):
            if network is not None:
                network.during(elapsed, spec.seconds)
            whole = int(min(spec.seconds, max(0.0, elapsed)))
            if progress_bar is not None and whole != progress_bar.n:
                progress_bar.update(whole - progress_bar.n)

        marks: dict = {}

        def ended() -> None:  # the run's end, before anything is read back or computed
            marks.update(time=time.time(), server=cpu_seconds(server.proc.pid), client=cpu_seconds(os.getpid()))
            marks["frames"] = server.get("/api/status")["video"]["frames"]

        if spec.client == "python":
            client = asyncio.run(python_client(server, spec, progress, ended))
        else:
            client = browser_client(server, spec, progress, work, ended)
        wall = marks.get("time", time.time()) - t_start
        raw = client.pop("raw")
        raw["camera_frames_in_run"] = marks.get("frames", frames0) - frames0
        cpu = {"server": 100 * (marks.get("server", cpu0["server"]) - cpu0["server"]) / wall}
        if spec.client == "python":
            cpu["client (python)"] = 100 * (marks.get("client", cpu0["client"]) - cpu0["client"]) / wall
        else:
            cpu["client (node + chromium)"] = 100 * client["client_cpu_s"] / wall
        # The picture's figures, after the run's end and before the server stops (it keeps what it sent).
        client["quality"] = picture_quality(server, client.pop("kept_lumas"), spec.scene == "still")
        sent = dict(emu.sent_at)
    finally:
        for p in busy:
            p.kill()
            p.wait()
        robot_timing = server.stop()
        emu.close()
        link_summary = network.stop() if network is not None else None
    if spec.robot == "spot":  # the arm moves in the Spot API's process: its own record
        raw["arm_onsets"] = robot_timing.get("arm_onsets", [])
        raw["spot_api_arm_received"] = robot_timing.get("arm_received", [])
    if spec.robot == "ros2":  # the base's commands as the robot got them, on this machine's clock
        raw["ros2_cmd_vel"] = robot_timing.get("cmd_vel", [])
        raw["ros2_trajectories"] = robot_timing.get("trajectory_received", [])
    result = analyse(spec, raw, client, client["steps"], sent, cpu, wall)
    if network is not None:
        result["network"] = network_figures(raw, network, link_summary, t_start, wall)
    if server.record_dir is not None:
        written = sum(p.stat().st_size for p in server.record_dir.glob("*/*.mcap"))
        result["record_bytes_per_min"] = 60.0 * written / wall
    (out_dir / "raw").mkdir(parents=True, exist_ok=True)
    picture = client.pop("ghost_picture", None)
    if picture:
        (out_dir / f"ghost_{spec.name}.png").write_bytes(base64.b64decode(picture.split(",", 1)[1]))
    (out_dir / "raw" / f"{spec.name}.json").write_text(json.dumps({"raw": raw, "client": client}, default=float))
    # The run's own folder (the pedal's link, the server's state and record) goes; its log is kept beside the figures.
    if (work / "server.log").exists():
        shutil.copy(work / "server.log", out_dir / "raw" / f"{spec.name}.server.log")
    shutil.rmtree(work, ignore_errors=True)
    return result


def run(
    quick: bool = False,
    out_dir: Path | None = None,
    matrix: bool = False,
    clients=("python", "browser"),
    baseline: bool = True,
    seconds: float | None = None,
    playout_compare: bool = False,
    robots=("sim",),
    record: bool = False,
    networks=(),
    only_networks: bool = False,
    audio: bool = False,
    camera: str = "sim",
    encoder: str = "auto",
    still: bool = True,
    fps60: bool = False,
    media_layer: bool = False,
    control_process: bool = False,
    pose_link: bool = False,
    busy: int = 0,
) -> dict:
    from tqdm import tqdm

    out_dir = Path(out_dir or "results/latency")
    out_dir.mkdir(parents=True, exist_ok=True)
    results = []
    specs = plan(
        quick,
        matrix,
        clients,
        baseline,
        seconds,
        playout_compare,
        robots,
        record,
        networks,
        audio,
        still,
        fps60,
        media_layer,
        control_process,
        pose_link,
    )
    if only_networks:
        specs = [s for s in specs if s.network]
    specs = [dataclasses.replace(s, camera=_camera(camera, out_dir, s.fps), encoder=encoder, busy=busy) for s in specs]
    for spec in specs:
        with tqdm(total=int(spec.seconds), desc=spec.name, unit="s", mininterval=1.0) as bar:
            results.append(run_one(spec, out_dir, bar))
    (out_dir / "latency.json").write_text(json.dumps(results, indent=1, default=float) + "\n")
    (out_dir / "latency.md").write_text(report(results))
    stage_plots(results, out_dir)
    network_plots(results, out_dir)
    picture_plot(results, out_dir)
    control_plot(results, out_dir)
    return flatten(results)


def _camera(camera: str, out_dir: Path, fps: float = 30.0) -> str:
    """A run's camera: the sim's renderer, or the file camera playing CLIP ("file" alone:
    the sim's clip at the run's rate, rendered into the results folder once, so a 60 fps
    run has a 60 fps camera)."""
    if camera == "sim":
        return camera
    kind, _, clip = camera.partition(":")
    if kind != "file":
        raise ValueError(f"--camera is sim, file or file:CLIP (got {camera!r})")
    if clip:
        if not Path(clip).exists():
            raise ValueError(f"no clip at {clip}")
        return f"file:{Path(clip).resolve()}"
    path = out_dir / ("sim_clip.mp4" if fps == 30.0 else f"sim_clip_{fps:g}fps.mp4")
    if not path.exists():
        from tqdm import tqdm

        from teleop_benchmarks.latency.clip import make_clip

        with tqdm(desc=f"rendering the clip at {fps:g} fps", unit="frame", mininterval=1.0) as bar:

            def progress(done: int, total: int) -> None:
                bar.total = total
                bar.update(done - bar.n)

            make_clip(path, fps=fps, progress=progress)
    return f"file:{path.resolve()}"


def flatten(results: list[dict]) -> dict:
    flat = {}
    for r in results:
        n = r["name"]
        for k in ("p50", "p95", "p99", "n"):
            flat[f"{n}.g2g_ms_{k}"] = r["glass_to_glass_ms"][k]
        flat[f"{n}.frame_ready_to_photon_ms_p50"] = r["frame_ready_to_photon_ms"]["p50"]
        flat[f"{n}.frame_ready_to_photon_ms_p99"] = r["frame_ready_to_photon_ms"]["p99"]
        for stage, p in r["stages_ms"].items():
            if p.get("n"):
                flat[f"{n}.stage_{stage}_ms_p50"] = p["p50"]
        flat[f"{n}.control_arrived_to_applied_ms_p99"] = r["control_ms"]["arrived_to_applied"]["p99"]
        flat[f"{n}.data_channel_one_way_ms_p95"] = r["data_channel_one_way_ms"]["p95"]
        flat[f"{n}.motion_to_photon_ms_p50"] = r["motion_to_photon_ms"]["p50"]
        if "motion_to_ghost_ms" in r:
            flat[f"{n}.motion_to_ghost_ms_p50"] = r["motion_to_ghost_ms"]["p50"]
            flat[f"{n}.motion_to_ghost_ms_p95"] = r["motion_to_ghost_ms"]["p95"]
        for k in ("p50", "p95", "p99"):
            flat[f"{n}.step_to_arm_moving_ms_{k}"] = r["motion_to_photon_stages_ms"]["step_to_arm_moving"][k]
        if "commanded_to_spot_api_received" in r["control_ms"]:
            received = r["control_ms"]["commanded_to_spot_api_received"]
            flat[f"{n}.commanded_to_spot_api_received_ms_p50"] = received["p50"]
        if "base_commanded_to_robot_received" in r["control_ms"]:
            received = r["control_ms"]["base_commanded_to_robot_received"]
            for k in ("p50", "p95", "p99"):
                flat[f"{n}.base_commanded_to_robot_received_ms_{k}"] = received[k]
        if "arm_arrived_to_robot_received" in r["control_ms"]:
            arm = r["control_ms"]["arm_commanded_to_robot_received"]
            for k in ("p50", "p95", "p99"):
                flat[f"{n}.arm_commanded_to_robot_received_ms_{k}"] = arm[k]
                flat[f"{n}.arm_arrived_to_robot_received_ms_{k}"] = r["control_ms"]["arm_arrived_to_robot_received"][k]
        for k in ("p50", "p99"):
            flat[f"{n}.control_arrived_to_commanded_ms_{k}"] = r["control_ms"]["arrived_to_commanded"][k]
        flat[f"{n}.pedal_to_base_ms_p50"] = r["pedal_to_base_command_ms"]["p50"]
        flat[f"{n}.delivered_fps"] = r["delivered_fps"]
        if r.get("keyframes") is not None:
            flat[f"{n}.keyframes"] = r["keyframes"]
        if "record_bytes_per_min" in r:
            flat[f"{n}.record_bytes_per_min"] = r["record_bytes_per_min"]
        for way, m in r.get("mouth_to_ear_ms", {}).items():
            flat[f"{n}.mouth_to_ear_{way}_ms_p50"] = m["p50"]
            flat[f"{n}.mouth_to_ear_{way}_ms_p95"] = m["p95"]
        flat[f"{n}.camera_fps"] = r["camera_fps"]
        if "picture" in r:
            flat[f"{n}.psnr_db_p50"] = r["picture"]["psnr_db"]["p50"]
            flat[f"{n}.ssim_p50"] = r["picture"]["ssim"]["p50"]
            flat[f"{n}.ssim_p5"] = r["picture"]["ssim"]["p5"]
            if "readability" in r["picture"]:
                sharp, rd = r["picture"]["sharp_after_s"], r["picture"]["readability"]
                flat[f"{n}.sharp_after_s"] = float("nan") if sharp is None else sharp
                first = r["picture"]["first_sharp_s"]
                flat[f"{n}.first_sharp_s"] = float("nan") if first is None else first
                stroke = rd["smallest_legible_stroke_mm"]
                flat[f"{n}.legible_stroke_mm"] = float("nan") if stroke is None else stroke
        if "network" in r:
            net = r["network"]
            flat[f"{n}.freezes"] = net["freezes"]
            flat[f"{n}.longest_freeze_ms"] = net["longest_freeze_ms"] or 0.0
            flat[f"{n}.false_holds"] = net["false_holds"]
            if net["hold_after_outage_ms"] is not None:
                flat[f"{n}.hold_after_outage_ms"] = net["hold_after_outage_ms"]
    return flat
