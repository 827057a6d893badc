"""`teleop bench sgraph`: graph update (one perception event recorded) and planning +
job selection time against graph size, 100 to 10,000 nodes."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from sgraph_link import planning
from sgraph_link.graph import SituationalGraph
from sgraph_link.grid import FREE, OCCUPIED, UNKNOWN
from sgraph_link.recording import GraphRecorder, RecorderSettings
from teleop_core.figures import figure
from teleop_core.stats import percentiles
from teleop_hardware.robot import DetectedObject, LocalGrid, PerceptionEvent

SPACING = 2.5  # m between neighbouring places


def synthetic(n_nodes: int, rng) -> tuple[SituationalGraph, float]:
    """A lattice of places (85 %) with goTo edges both ways, frontiers (10 %) and hazards
    (5 %) with their rule edges; returns it and the side of the area in metres."""
    n_places = max(4, int(0.85 * n_nodes))
    side = int(math.ceil(math.sqrt(n_places)))
    sg = SituationalGraph()
    ids = {}
    for k in range(n_places):
        i, j = divmod(k, side)
        ids[i, j] = sg.add_place(j * SPACING + rng.uniform(-0.3, 0.3), i * SPACING + rng.uniform(-0.3, 0.3))
    for (i, j), a in ids.items():
        for di, dj in ((0, 1), (1, 0)):
            b = ids.get((i + di, j + dj))
            if b is not None:
                d = math.dist(sg.xy(a), sg.xy(b))
                sg.add_behavior(a, b, "goTo", d)
                sg.add_behavior(b, a, "goTo", d)
    places = list(ids.values())
    for _ in range(int(0.10 * n_nodes)):
        p = places[rng.integers(len(places))]
        x, y = sg.xy(p)
        f = sg.add_frontier(x + rng.uniform(-1, 1), y + rng.uniform(-1, 1), 20, rng.uniform(0.5, 3), source=p)
        sg.add_behavior(p, f, "goTo", 1.0, rule="h1", reward=12.0)
    for k in range(int(0.05 * n_nodes)):
        p = places[rng.integers(len(places))]
        x, y = sg.xy(p)
        o = sg.add_object(f"hazard_{k}", "bottle", (x + 0.8, y, 0.8), seen_from=p)
        sg.add_behavior(p, o, "requestTeleop", 2.0, [o], rule="h4", reward=50.0)
    return sg, side * SPACING


def local_grid(x, y, rng, size=20.0, res=0.1) -> LocalGrid:
    n = int(size / res)
    cells = np.full((n, n), UNKNOWN, np.int8)
    r, c = np.mgrid[0:n, 0:n]
    inside = np.hypot(r - n / 2, c - n / 2) < n / 2 - 2
    cells[inside] = FREE
    walls = rng.random((n, n)) < 0.01
    cells[walls & inside] = OCCUPIED
    return LocalGrid(x - size / 2, y - size / 2, res, cells)


def run(quick: bool = False, out_dir: Path | None = None) -> dict:
    from tqdm import tqdm

    sizes = [100, 1000, 10000] if quick else [100, 300, 1000, 3000, 10000]
    reps = 8 if quick else 30
    rng = np.random.default_rng(7)
    results = {}
    for n in tqdm(sizes, desc="graph sizes", unit="graph"):
        sg, side = synthetic(n, rng)
        rec = GraphRecorder(
            sg, settings=RecorderSettings(map_origin=(-15.0, -15.0), map_size=(side + 30.0, side + 30.0))
        )
        places = sg.nodes("place")
        update, choose = [], []
        for k in range(reps):
            p = places[rng.integers(len(places))]
            x, y = sg.xy(p)
            x, y = x + rng.uniform(-1.5, 1.5), y + rng.uniform(-1.5, 1.5)
            ev = PerceptionEvent(
                float(k),
                np.array([x, y, 0.0]),
                [DetectedObject(f"seen_{n}_{k}", "person", np.array([x + 1, y, 1.0]))],
                local_grid(x, y, rng),
            )
            t0 = time.perf_counter()
            res = rec.record(ev)
            update.append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            job = planning.select_job(sg, res.place, "fast")
            if job is not None:
                planning.plan(sg, res.place, job.target)
            choose.append((time.perf_counter() - t0) * 1e3)
        results[n] = {
            "nodes": sg.g.number_of_nodes(),
            "edges": sg.g.number_of_edges(),
            "update": percentiles(update),
            "plan": percentiles(choose),
        }
    figures = {}
    for n, r in results.items():
        for what in ("update", "plan"):
            for k, v in r[what].items():
                figures[f"{what}_ms_{k}_n{n}"] = v
        figures[f"nodes_n{n}"] = r["nodes"]
        figures[f"edges_n{n}"] = r["edges"]
    if out_dir is not None:
        _plot(results, Path(out_dir))
    return figures


def _plot(results: dict, out_dir: Path) -> None:
    n = [r["nodes"] for r in results.values()]
    with figure(out_dir / "sgraph_bench.png", figsize=(7, 4.5)) as (fig, ax):
        for what, label, colour in (
            ("update", "graph update (one perception event)", "tab:blue"),
            ("plan", "planning + job selection", "tab:orange"),
        ):
            p50 = [r[what]["p50"] for r in results.values()]
            p95 = [r[what]["p95"] for r in results.values()]
            ax.plot(n, p50, "o-", color=colour, label=f"{label}, p50")
            ax.plot(n, p95, "s--", color=colour, alpha=0.6, label=f"{label}, p95")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("graph size (nodes)")
        ax.set_ylabel("time (ms)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title("Situational Graph: update and planning time against size")
