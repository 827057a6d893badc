"""The latency benchmark runs end to end and produces sane figures (a smoke test: it
asserts that figures exist and make sense, not how fast anything is)."""

import json
import math

from teleop_benchmarks import latency as latency_bench


def test_latency_bench_through_the_sim_the_spot_api_and_ros2_in_one_run(tmp_path):
    """`teleop bench latency --robot sim,spot,ros2 --control-process`: the same controller
    steps through the in-process sim, through the Spot backend to `teleop sim spot-api` in its
    own process and through the ROS 2 backend over DDS to `teleop sim ros2` in its own (with
    the arm driven from the server's loop, and from a control process), in one run; the sim's
    run with its figures, stages, picture and plots, and the still picture before it."""
    figures = latency_bench.run(
        quick=True,
        out_dir=tmp_path,
        clients=("python",),
        baseline=False,
        seconds=7.0,
        robots=("sim", "spot", "ros2"),
        control_process=True,
    )
    name = "python-ours-h264-1920x960@30"
    # Standing still first: the picture sharp within seconds, the label board legible.
    still = f"{name}-still"
    assert 0.0 <= figures[f"{still}.first_sharp_s"] < 5.0
    assert 1.5 <= figures[f"{still}.legible_stroke_mm"] <= 16.0
    assert figures[f"{still}.ssim_p50"] >= 0.97
    assert "legible stroke" in (tmp_path / "latency.md").read_text()
    assert figures[f"{name}.g2g_ms_n"] > 10
    for key in (
        "g2g_ms_p50",
        "g2g_ms_p95",
        "frame_ready_to_photon_ms_p50",
        "data_channel_one_way_ms_p95",
        "pedal_to_base_ms_p50",
        "control_arrived_to_applied_ms_p99",
    ):
        v = figures[f"{name}.{key}"]
        assert math.isfinite(v) and 0 < v < 5000, (key, v)
    assert figures[f"{name}.g2g_ms_p50"] <= figures[f"{name}.g2g_ms_p95"]
    assert figures[f"{name}.frame_ready_to_photon_ms_p50"] < figures[f"{name}.g2g_ms_p50"]
    assert figures[f"{name}.delivered_fps"] > 1
    result = json.loads((tmp_path / "latency.json").read_text())[1]
    assert result["name"] == name
    stages = result["stages_ms"]
    assert {"render", "remap", "encode", "network_decode"} <= set(stages)
    assert all(stages[s]["n"] > 0 and stages[s]["p50"] >= 0 for s in ("render", "remap", "encode"))
    assert result["cpu_percent"]["server"] > 0
    for png in ("latency_distribution.png", "latency_stages.png", "latency_picture.png"):
        assert (tmp_path / png).stat().st_size > 5000
    assert "glass-to-glass" in (tmp_path / "latency.md").read_text()
    # The picture beside its latency: the decoded luma against the one sent.
    assert 25.0 < figures[f"{name}.psnr_db_p50"] <= 99.0
    assert 0.5 < figures[f"{name}.ssim_p5"] <= figures[f"{name}.ssim_p50"] <= 1.0
    assert "The picture" in (tmp_path / "latency.md").read_text()
    # The arm followed each step, on every robot.
    spot, ros2 = f"{name}-spot-api", f"{name}-ros2"
    for run in (name, spot):
        moving = figures[f"{run}.step_to_arm_moving_ms_p50"]
        assert math.isfinite(moving) and 0 < moving < 2000, (run, moving)
    # Through the Spot API: each arm command to the robot's API.
    received = figures[f"{spot}.commanded_to_spot_api_received_ms_p50"]
    assert math.isfinite(received) and 0 < received < 1000, received
    assert math.isnan(figures[f"{spot}.motion_to_photon_ms_p50"])  # the test pattern does not show the arm
    assert "Spot API received" in (tmp_path / "latency.md").read_text()
    # Through ROS 2: each pedal frame's base command to the first cmd_vel the robot got
    # after it, each controller sample's arm command to the first trajectory its controller took.
    received = figures[f"{ros2}.base_commanded_to_robot_received_ms_p50"]
    assert math.isfinite(received) and 0 < received < 200, received
    assert received <= figures[f"{ros2}.base_commanded_to_robot_received_ms_p99"]
    arm = figures[f"{ros2}.arm_commanded_to_robot_received_ms_p50"]
    assert math.isfinite(arm) and 0 < arm < 200, arm
    assert math.isnan(figures[f"{ros2}.motion_to_photon_ms_p50"])  # a robot of another make, and the test pattern
    # With the arm in a control process of its own: each sample's arm command, and the
    # trajectory the robot took, from its arrival; the plot beside the server's loop.
    process = f"{ros2}-control-process"
    for run in (ros2, process):
        sent, took = (
            figures[f"{run}.{k}"]
            for k in ("control_arrived_to_commanded_ms_p99", "arm_arrived_to_robot_received_ms_p99")
        )
        assert math.isfinite(sent) and 0 < sent <= took < 1000, (run, sent, took)
    assert figures[f"{ros2}.arm_commanded_to_robot_received_ms_p50"] > 0
    assert (tmp_path / "control_process.png").stat().st_size > 5000
    assert "in shared memory" in (tmp_path / "latency.md").read_text()


def test_latency_bench_over_the_test_network_beside_plain_aiortc(tmp_path):
    """`teleop bench latency --network outage`: ours and plain aiortc relay-only through
    coturn, the robot's uplink through the impaired link with a 2 s outage mid-run: the
    outage is seen as a hold, and freezes, false holds and a plot come out."""
    figures = latency_bench.run(
        still=False,
        quick=True,
        out_dir=tmp_path,
        clients=("python",),
        seconds=8.0,
        networks=("outage",),
        only_networks=True,
    )
    for name in ("python-ours-h264-1920x960@30-net-outage", "python-plain-aiortc-h264-1920x960@30-net-outage"):
        assert figures[f"{name}.g2g_ms_n"] > 5, name
        assert figures[f"{name}.freezes"] >= 1  # the outage froze the picture
        assert figures[f"{name}.longest_freeze_ms"] > 1500  # for about its two seconds
        assert 0 < figures[f"{name}.hold_after_outage_ms"] < 2000  # and held the robot within it
        assert figures[f"{name}.false_holds"] >= 0
    results = json.loads((tmp_path / "latency.json").read_text())
    assert results[0]["network"]["link"]["up"]["lost"] > 0  # the outage dropped the robot's packets
    assert (tmp_path / "network_outage.png").stat().st_size > 5000
    assert "Over the test network" in (tmp_path / "latency.md").read_text()


def test_latency_bench_with_two_way_audio_beside_the_same_run_without(tmp_path):
    """`teleop bench latency --audio`: the page in Chromium hears the robot's bursts and
    speaks its own back; mouth-to-ear each way, and glass-to-glass with audio on and off."""
    figures = latency_bench.run(
        still=False, quick=True, out_dir=tmp_path, clients=("browser",), baseline=False, seconds=8.0, audio=True
    )
    plain, audio = "browser-ours-h264-1920x960@30", "browser-ours-h264-1920x960@30-audio"
    for way in ("robot_to_page", "page_to_robot"):
        p50, p95 = figures[f"{audio}.mouth_to_ear_{way}_ms_p50"], figures[f"{audio}.mouth_to_ear_{way}_ms_p95"]
        assert math.isfinite(p50) and 0 < p50 <= p95 < 800, (way, p50, p95)
    for name in (plain, audio):
        assert figures[f"{name}.g2g_ms_n"] > 10 and math.isfinite(figures[f"{name}.g2g_ms_p50"])
        # The page's own decoded picture against the one sent, as for the Python client.
        assert 25.0 < figures[f"{name}.psnr_db_p50"] <= 99.0, name
        assert 0.5 < figures[f"{name}.ssim_p5"] <= figures[f"{name}.ssim_p50"] <= 1.0, name
    assert "mouth-to-ear" in (tmp_path / "latency.md").read_text()
    # The gripper's ghost, from the same controller steps: drawn long before the video shows the arm.
    ghost, photon = figures[f"{plain}.motion_to_ghost_ms_p50"], figures[f"{plain}.motion_to_photon_ms_p50"]
    assert math.isfinite(ghost) and 0 < ghost < photon, (ghost, photon)
    assert "motion-to-ghost" in (tmp_path / "latency.md").read_text()
    assert (tmp_path / "motion_to_ghost.png").stat().st_size > 10_000
    assert (tmp_path / f"ghost_{plain}.png").stat().st_size > 10_000


def test_the_bandwidth_drop_bench_runs_both_ways_and_plots_them(tmp_path):
    """`teleop bench drop --quick`: one drop with the transport-wide feedback and one
    without, their figures and the plot (what the feedback buys is the remote-link
    tests' to show)."""
    from teleop_benchmarks import bandwidth_drop

    results = bandwidth_drop.run(quick=True, out_dir=tmp_path)
    assert results["runs_each"] == 1
    for name in ("feedback", "without"):
        assert math.isfinite(results[f"{name}.longest_gap_ms_p50"]), results
        assert results[f"{name}.never_under_cap"] == 0, results
    assert (tmp_path / "bandwidth_drop.png").stat().st_size > 10_000


def test_latency_bench_with_the_file_camera_playing_a_clip_of_the_sim(tmp_path):
    """`teleop bench latency --camera file:CLIP`: the stack alone, the renderer out of the
    run: the file camera plays the clip at its rate, and the picture still measures."""
    from teleop_benchmarks.latency.clip import make_clip

    clip = make_clip(tmp_path / "clip.mp4", seconds=1.5)
    figures = latency_bench.run(
        still=False,
        quick=True,
        out_dir=tmp_path,
        clients=("python",),
        baseline=False,
        seconds=5.0,
        camera=f"file:{clip}",
    )
    name = "python-ours-h264-1920x960@30-file-camera"
    assert figures[f"{name}.g2g_ms_n"] > 10
    assert 20.0 < figures[f"{name}.camera_fps"] < 40.0, "played at the clip's rate"
    assert figures[f"{name}.stage_render_ms_p50"] == 0.0, "nothing rendered in the run"
    assert math.isnan(figures[f"{name}.motion_to_photon_ms_p50"]), "a recorded clip does not show the arm move now"
    assert 25.0 < figures[f"{name}.psnr_db_p50"] <= 99.0
    assert figures[f"{name}.frame_ready_to_photon_ms_p50"] <= figures[f"{name}.frame_ready_to_photon_ms_p99"]
