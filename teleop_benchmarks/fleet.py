"""`teleop bench fleet`: the control station at scale, on this machine's loopback.

- Allocation time against robots x places: the station's allocation over each robot's
  offers (its best 50 jobs, as a robot's server sends), and the worst case of every
  robot offering every place.
- `teleop station` in its own process with simulated robots publishing at the real rates
  (a state every 0.5 s, its 50 jobs with every fifth, a new place every 2 s, an object now and then):
  a robot's change -> the station's state p50/p95/p99, the station's CPU and memory,
  bytes a minute per robot; on loopback, and over UDP through the test network's good-4G
  profile.
"""

from __future__ import annotations

import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from teleop_core.stats import percentiles

TOKEN = "bench-fleet"


def _state_with_jobs(rng: random.Random, places: int, jobs: int = 50) -> dict:
    offered = rng.sample(range(places), min(jobs, places))
    return {
        "pose": [rng.uniform(0, 50), rng.uniform(0, 50), 0.0],
        "capabilities": ["arm", "gripper"],
        "commander": "autonomy",
        "jobs": [
            {
                "target": f"f{j}",
                "kind": "frontier",
                "x": j % 71 * 1.3,
                "y": j // 71 * 1.3,
                "reward": 12.0,
                "cost": rng.uniform(0, 30),
                "needs": [],
            }
            for j in offered
        ],
    }


def allocation_times(robots_list=(2, 5, 10, 20), places_list=(500, 2000, 5000), repeats: int = 5) -> dict:
    from teleop_fleet.allocation import Offer, RobotSlot, allocate
    from teleop_fleet.fleet_state import FleetState

    rng = random.Random(7)
    out = {}
    for robots in robots_list:
        for places in places_list:
            fleet = FleetState()
            for i in range(robots):
                fleet.on_state(f"r{i}", _state_with_jobs(rng, places), 0.0)
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                fleet.allocate(0.0)
                times.append((time.perf_counter() - t0) * 1e3)
            out[f"allocate_{robots}x{places}_ms"] = percentiles(times)
            slots = [RobotSlot(f"r{i}", frozenset({"arm"})) for i in range(robots)]
            offers = [Offer(s.name, f"p{j}", 12.0, rng.uniform(0, 30)) for s in slots for j in range(places)]
            t0 = time.perf_counter()
            allocate(slots, offers)
            out[f"allocate_all_{robots}x{places}_ms"] = (time.perf_counter() - t0) * 1e3
    return out


class SimulatedRobot:
    """A robot's server as its link sees it, growing its graph at a mission's pace."""

    def __init__(self, name: str, seed: int):
        self.name, self.rng = name, random.Random(seed)
        self.nodes: dict[str, dict] = {}
        self.lock = threading.Lock()
        self.state = _state_with_jobs(self.rng, 2000)

    def grow(self, k: int) -> None:
        with self.lock:
            self.nodes[f"p{k}"] = {"kind": "place", "x": k * 0.8, "y": self.rng.uniform(0, 20)}
            if k % 10 == 0:
                self.nodes[f"o_{self.name}_{k}"] = {
                    "kind": "object",
                    "x": k * 0.8,
                    "y": 1.0,
                    "label": "bottle",
                    "status": "new",
                }

    def fleet_state(self) -> dict:
        """Its jobs' costs drift as it moves, as a robot's do."""
        for job in self.state["jobs"]:
            job["cost"] = round(max(0.0, job["cost"] + self.rng.uniform(-0.3, 0.3)), 2)
        return dict(self.state, jobs=[dict(j) for j in self.state["jobs"]])

    def fleet_nodes(self) -> dict:
        with self.lock:
            return {k: dict(v) for k, v in self.nodes.items()}

    def fleet_command(self, command: dict) -> None:
        pass


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _wait_up(hport: int, timeout: float = 30.0) -> None:
    import httpx

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if httpx.get(
                f"http://127.0.0.1:{hport}/api/fleet", headers={"Authorization": f"Bearer {TOKEN}"}
            ).is_success:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise RuntimeError("teleop station did not come up")


def station_under_load(robots: int, seconds: float, network: str | None = None, relay: bool = False) -> dict:
    """`network`: the robots' links over UDP through the test network's profile of that name;
    `relay`: the robots join a region's router (`teleop station --relay-to`), which joins
    the station's (federation, one hop more)."""
    import contextlib

    from teleop_netlab.impaired_link import ImpairedLink

    with contextlib.ExitStack() as stack:
        return _station_run(robots, seconds, network, stack, ImpairedLink, relay)


def _start_relay(zport: int, stack) -> tuple[int, subprocess.Popen]:
    from teleop_core.ports import free_port

    rport = free_port()
    cmd = [sys.executable, "-m", "teleop_server.cli", "station", "--relay-to", f"tcp/127.0.0.1:{zport}"]
    proc = subprocess.Popen(
        [*cmd, "--listen", f"tcp/127.0.0.1:{rport}", "--exit-with-parent"], stdout=subprocess.PIPE, text=True
    )
    stack.callback(lambda: (proc.terminate(), proc.wait(timeout=20)))
    proc.stdout.readline()  # it says so once its router listens
    return rport, proc


def _station_run(robots: int, seconds: float, network, stack, impaired, relay: bool = False) -> dict:
    import httpx
    from tqdm import tqdm

    from teleop_core.ports import free_port
    from teleop_fleet.link import FleetLink, FleetSettings

    zport, hport = free_port(), free_port()
    env = dict(os.environ, TELEOP_STATION_TOKEN=TOKEN)
    proto = "udp" if network else "tcp"
    cmd = [sys.executable, "-m", "teleop_server.cli", "station", "--listen", f"{proto}/127.0.0.1:{zport}"]
    proc = subprocess.Popen([*cmd, "--http-port", str(hport), "--exit-with-parent"], env=env, stdout=subprocess.DEVNULL)
    sims = [SimulatedRobot(f"r{i}", i) for i in range(robots)]
    links = []
    try:
        _wait_up(hport)  # the station's router and API up before the robots dial it
        dial, relay_proc = zport, None
        if network:
            dial = stack.enter_context(impaired(("127.0.0.1", zport), network)).port
        elif relay:
            dial, relay_proc = _start_relay(zport, stack)
        links = [FleetLink(s, FleetSettings(f"{proto}/127.0.0.1:{dial}", s.name)) for s in sims]
        for link in links:
            link.start()
        cpu0, t0, rss = _cpu_seconds(proc.pid), time.monotonic(), []
        relay_cpu0, relay_rss = _cpu_seconds(relay_proc.pid) if relay_proc else 0.0, []
        bytes0 = [link.bytes_sent for link in links]
        k = 0
        with tqdm(
            total=seconds,
            desc=f"station with {robots} robots" + (" through a relay" if relay else ""),
            unit="s",
            mininterval=1.0,
        ) as bar:
            while time.monotonic() - t0 < seconds:
                for s in sims:
                    s.grow(k)
                k += 1
                rss.append(_rss_mb(proc.pid))
                if relay_proc is not None:
                    relay_rss.append(_rss_mb(relay_proc.pid))
                time.sleep(2.0)  # a new place every 2 s, each robot
                bar.update(2.0)
        wall = time.monotonic() - t0
        cpu = _cpu_seconds(proc.pid) - cpu0
        relay_cpu = _cpu_seconds(relay_proc.pid) - relay_cpu0 if relay_proc else None
        sent = [link.bytes_sent - b for link, b in zip(links, bytes0)]
        stats = httpx.get(
            f"http://127.0.0.1:{hport}/api/fleet/stats", headers={"Authorization": f"Bearer {TOKEN}"}
        ).json()
    finally:
        for link in links:
            link.stop()
        proc.terminate()
        proc.wait(timeout=20)
    lag = {p: (float("nan") if v is None else v) for p, v in stats["lag_ms"].items()}
    name = f"station_{robots}_robots" + (f"_{network}" if network else "") + ("_through_a_relay" if relay else "")
    out = (
        {}
        if relay_cpu is None
        else {f"{name}.relay_cpu_percent": 100.0 * relay_cpu / wall, f"{name}.relay_rss_mb_max": max(relay_rss)}
    )
    return out | {
        f"{name}.change_to_station_ms": lag,
        f"{name}.cpu_percent": 100.0 * cpu / wall,
        f"{name}.rss_mb_max": float(np.max(rss)) if rss else float("nan"),
        f"{name}.bytes_per_minute_per_robot": float(np.mean(sent)) * 60.0 / wall,
        f"{name}.changes_applied": float(stats["applied"]),
    }


def run(quick: bool = False, out_dir: Path | None = None) -> dict:
    nested = allocation_times(places_list=(500, 5000) if quick else (500, 2000, 5000), repeats=3 if quick else 5)
    for robots in (5,) if quick else (2, 20):
        nested |= station_under_load(robots, 10.0 if quick else 40.0)
    nested |= station_under_load(2, 10.0 if quick else 40.0, network="good-4g")
    nested |= station_under_load(5 if quick else 20, 10.0 if quick else 40.0, relay=True)
    flat: dict = {}
    for key, v in nested.items():
        if isinstance(v, dict):
            for p, x in v.items():
                flat[f"{key}_{p}"] = x
        else:
            flat[key] = v
    if out_dir is not None:
        _plot(nested, out_dir / "fleet_allocation.png")
    return flat


def _plot(nested: dict, path: Path) -> None:
    from teleop_core.figures import figure

    with figure(path, 1, 1, figsize=(6, 4)) as (_fig, ax):
        for robots in (2, 5, 10, 20):
            points = sorted(
                (int(k.split("x")[1].split("_")[0]), v["p50"])
                for k, v in nested.items()
                if k.startswith(f"allocate_{robots}x") and isinstance(v, dict)
            )
            if points:
                ax.plot(*zip(*points), marker="o", label=f"{robots} robots")
        ax.set_xlabel("places in the merged graph")
        ax.set_ylabel("allocation p50 (ms)")
        ax.set_title("station allocation (each robot offers its best 50 jobs)")
        ax.legend()
