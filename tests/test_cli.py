"""The `teleop` entry point: help, snapshot, benchmark figures."""

import json
import subprocess
import sys

import cv2
import numpy as np


def _teleop(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "teleop_server.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def test_help_lists_subcommands():
    out = _teleop("--help")
    assert out.returncode == 0
    for name in ("sim", "bench", "pedal", "serve"):
        assert name in out.stdout


def test_snapshot_writes_a_side_by_side_fisheye_png(tmp_path):
    path = tmp_path / "snap.png"
    out = _teleop("sim", "snapshot", str(path), "--eye-size", "320")
    assert out.returncode == 0, out.stderr
    img = cv2.imread(str(path))
    assert img.shape == (320, 640, 3)
    # Corners lie outside both image circles (black); the centres see the lab.
    assert img[0, 0].sum() == 0 and img[0, 639].sum() == 0
    assert img[160, 160].sum() > 0 and img[160, 480].sum() > 0


def test_bench_sim_quick_writes_flat_json(tmp_path):
    path = tmp_path / "sim.json"
    out = _teleop("bench", "sim", "--quick", "--json", str(path), "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    figures = json.loads(path.read_text())
    assert all(isinstance(v, (int, float)) for v in figures.values())
    assert figures["physics_rate_hz"] > 0 and np.isfinite(figures["camera_frame_ms_p50"])
    assert (tmp_path / "sim_bench.png").stat().st_size > 1000


def test_unknown_benchmark_is_a_clear_error():
    out = _teleop("bench", "nope")
    assert out.returncode != 0
    assert "invalid choice" in out.stderr


def test_sim_run_reports_status_and_stops_by_itself():
    out = _teleop("sim", "run", "--seconds", "2.5", "--eye-size", "240", timeout=120)
    assert out.returncode == 0, out.stderr
    lines = [line for line in out.stdout.splitlines() if line.startswith("t=")]
    assert len(lines) >= 2
    assert "physics late ticks" in lines[-1]


def test_serve_starts_over_https_with_its_own_certificate_and_stops_on_ctrl_c(tmp_path):
    import signal
    import time

    import httpx

    from teleop_server.serve import free_port

    port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "teleop_server.cli",
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--token",
            "s3cret",
            "--eye-size",
            "240",
            "--state-dir",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        t0 = time.monotonic()
        banner = []
        for line in proc.stdout:
            banner.append(line)
            if "Ctrl-C stops" in line:
                break
        started = time.monotonic() - t0
        text = "".join(banner)
        assert f"https://127.0.0.1:{port}/?token=s3cret" in text, text
        assert "adb reverse" in text and "fingerprint" in text
        cert = tmp_path / "tls" / "cert.pem"
        import ssl

        trust = ssl.create_default_context(cafile=str(cert))  # the printed certificate, and only it
        r = httpx.get(f"https://127.0.0.1:{port}/api/status", verify=trust, headers={"Authorization": "Bearer s3cret"})
        assert r.status_code == 200 and r.json()["mode"] == "nobody"
        assert httpx.get(f"https://127.0.0.1:{port}/api/status", verify=trust).status_code == 401
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
        assert "teleop server stopped." in proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert started < 30, f"took {started:.1f} s to start"
