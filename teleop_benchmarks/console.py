"""`teleop bench console`: how fast the operator console shows a change of the graph,
and the frame rate it keeps, in a building of 1,000, 5,000 and 20,000 places.

The server runs with an external S-graph system (`--autonomy external`), so the graph
can be set to any size: the building of `teleop bench ingest` (rooms behind doors, a
hazard in every tenth), loaded whole. At each size the bench changes the graph again
and again (one new frontier each time, a numbered change through the S-graph API) and
the real console in headless Chromium says when it first drew that node: the change's
latency, from the API's answer to the screen (the server gathers changes ten times a
second and diffs the graph every other time, so up to 0.2 s of it is waiting for the
next diff). Then it pans the map for a few seconds, redrawing every frame, and counts
frames; the console has fitted its view to the whole building, so every node is on the
screen while it pans.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import httpx

from teleop_benchmarks.ingest import building
from teleop_core.figures import commit_label, figure
from teleop_core.stats import percentiles

SIZES = (1000, 5000, 20000)
QUICK_SIZES = (200, 1000)


def building_doc(places: int) -> dict:
    nodes, edges = building(places)
    return {"format": "behavior-oriented-sgraph/1", "version": f"b{places}", "nodes": nodes, "edges": edges}


def frontier_change(places: int, k: int) -> dict:
    """The k-th change: a frontier beside place k, and the edge to it."""
    at = f"p{(k * 37) % places}"
    node = {"id": f"front{places}.{k}", "kind": "frontier", "position": [-1.0 - 0.3 * (k % 10), 0.3 * k]}
    edge = {"source": at, "target": node["id"], "behavior": "goTo", "cost": 1.0}
    return {"version": f"b{places}", "seq": k, "add": {"nodes": [node], "edges": [edge]}}


def _js(browser, expr):
    return browser.eval(expr=expr).get("value")


def run(quick: bool = False, out_dir: Path | None = None) -> dict:
    from tqdm import tqdm

    from teleop_clients.browser_operator import BrowserOperator
    from teleop_server.config import ServerConfig, VideoSettings
    from teleop_server.serve import ServerThread

    sizes = QUICK_SIZES if quick else SIZES
    changes = 8 if quick else 20
    cfg = ServerConfig(
        http=True,
        host="127.0.0.1",
        port=0,
        autonomy="external",
        camera="test-pattern",
        video=VideoSettings(eye_size=240, fps=15),
    )
    results: dict = {}
    per_size: dict[int, dict] = {}
    with ServerThread(cfg) as srv, BrowserOperator() as b:
        hub = srv.runtime.console
        auth = {"Authorization": f"Bearer {cfg.sgraph_token}"}
        http = httpx.Client(base_url=srv.url, headers=auth, timeout=60)
        b.open(url=f"{srv.url}/console?token={cfg.token}&name=bench", xr=False, page_only=True, width=1400, height=900)
        b.wait_for(expr="window.teleopConsole && window.teleopConsole.stats.fulls > 0")
        with tqdm(total=len(sizes) * changes, desc="graph changes", unit="change", mininterval=1.0) as bar:
            for n in sizes:
                latencies = []
                hub.gather_ms.clear()
                doc = building_doc(n)
                http.put("/api/sgraph", content=json.dumps(doc)).raise_for_status()
                total = len(doc["nodes"])
                b.wait_for(expr=f"Object.keys(teleopConsole.model.nodes).length >= {total}", ms=120000, timeout=130)
                for k in range(1, changes + 1):
                    http.post("/api/sgraph/changes", content=json.dumps(frontier_change(n, k))).raise_for_status()
                    changed = time.time() * 1e3
                    drawn = b.wait_for(expr=f"teleopConsole.drawnAt('front{n}.{k}')", ms=20000, timeout=30)["value"]
                    latencies.append(drawn - changed)
                    bar.update(1)
                    time.sleep(0.05)
                on_screen = _js(b, "teleopConsole.stats.drawn.onScreen")
                frames = _js(b, "teleopConsole.measureFrames(3000)")
                gather = percentiles(list(hub.gather_ms), (50, 95))
                per_size[n] = {
                    "latency": percentiles(latencies, (50, 95, 99)),
                    "frames": frames,
                    "gather": gather,
                    "on_screen": on_screen,
                    "nodes": total + changes,
                }
        http.close()
    for n, r in per_size.items():
        results[f"places_{n}.update_latency_ms_p50"] = r["latency"]["p50"]
        results[f"places_{n}.update_latency_ms_p95"] = r["latency"]["p95"]
        results[f"places_{n}.update_latency_ms_p99"] = r["latency"]["p99"]
        results[f"places_{n}.fps"] = float(r["frames"]["fps"])
        results[f"places_{n}.draw_ms_p50"] = float(r["frames"]["draw_ms_p50"])
        results[f"places_{n}.draw_ms_p95"] = float(r["frames"]["draw_ms_p95"])
        results[f"places_{n}.server_gather_ms_p50"] = r["gather"]["p50"]
        results[f"places_{n}.server_gather_ms_p95"] = r["gather"]["p95"]
        results[f"places_{n}.nodes_on_screen_after_fitting"] = r["on_screen"]
        results[f"places_{n}.nodes"] = r["nodes"]
    if out_dir is not None:
        _plot(per_size, Path(out_dir))
    return results


def _plot(per_size: dict, out_dir: Path) -> None:
    sizes = sorted(per_size)
    with figure(out_dir / "console.png", 1, 2, figsize=(10, 4)) as (fig, (ax1, ax2)):
        for p, style in (("p50", "o-"), ("p95", "s--")):
            ax1.plot(sizes, [per_size[n]["latency"][p] for n in sizes], style, label=f"change -> screen {p}")
        ax1.plot(sizes, [per_size[n]["gather"]["p95"] for n in sizes], "^:", label="server gathering p95")
        ax1.set_xlabel("places in the graph")
        ax1.set_ylabel("ms")
        ax1.set_title("console update latency")
        ax1.legend()
        ax1.grid(alpha=0.3)
        ax2.plot(sizes, [per_size[n]["frames"]["fps"] for n in sizes], "o-", label="frames/s while panning")
        ax2.plot(sizes, [per_size[n]["frames"]["draw_ms_p95"] for n in sizes], "s--", label="draw ms p95")
        ax2.set_xlabel("places in the graph")
        ax2.set_title("console frame rate (headless Chromium, software)")
        ax2.legend()
        ax2.grid(alpha=0.3)
        fig.suptitle(f"teleop bench console ({commit_label()})")
