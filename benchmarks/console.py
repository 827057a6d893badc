"""`teleop bench console`: how fast the operator console shows a change of the graph,
and the frame rate it keeps, as the graph grows to 1,000 places.

The server runs with an external S-graph system (`--autonomy external`), so the graph
can be set to any size: a grid of places joined by goTo edges both ways, frontiers
around it and a few objects. At each size the bench changes the graph again and again
(one new frontier each time, through the S-graph API) and the real console in headless
Chromium says when it first drew that node: the change's latency, from the API's
answer to the screen (the server gathers changes ten times a second and diffs the graph
every other time, so up to 0.2 s of it is waiting for the next diff). Then it pans the
map for a few seconds, redrawing every frame, and counts frames.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import httpx

from core.stats import percentiles
from sgraph_link.graph import SituationalGraph

SIZES = (50, 250, 500, 1000)
QUICK_SIZES = (20, 200)


def grid_graph(places: int, extra_frontiers: int = 0) -> SituationalGraph:
    """`places` places 1.5 m apart on a grid, goTo both ways to their neighbours, a
    frontier per ten places and an object per fifty."""
    sg = SituationalGraph()
    cols = max(1, math.ceil(math.sqrt(places * 1.6)))
    ids = []
    for i in range(places):
        r, c = divmod(i, cols)
        ids.append(sg.add_place(1.5 * c, 1.5 * r, node_id=f"p{i}"))
    for i, a in enumerate(ids):
        r, c = divmod(i, cols)
        for j in (i + 1 if c + 1 < cols else None, i + cols):
            if j is not None and j < len(ids):
                sg.add_behavior(a, ids[j], "goTo", 1.5)
                sg.add_behavior(ids[j], a, "goTo", 1.5)
    for i in range(0, places, 10):
        x, y = sg.xy(ids[i])
        f = sg.add_frontier(x + 0.7, y + 0.7, 10, 1.0, ids[i])
        sg.add_behavior(ids[i], f, "goTo", 1.0, rule="h1", reward=12.0)
    for i in range(0, places, 50):
        x, y = sg.xy(ids[i])
        sg.add_object(f"bottle_{i}", "bottle", [x + 0.4, y - 0.4, 0.8], seen_from=ids[i])
        sg.add_behavior(ids[i], f"bottle_{i}", "requestTeleop", 3.0, rule="h4", reward=50.0)
    for k in range(extra_frontiers):
        sg.add_frontier(-2.0 - 0.5 * (k % 20), 0.5 * (k // 20), 5, 1.0, ids[0])
    return sg


def _js(browser, expr):
    return browser.eval(expr=expr).get("value")


def run(quick: bool = False, out_dir: Path | None = None) -> dict:
    from tqdm import tqdm

    from clients.browser_operator import BrowserOperator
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
        http = httpx.Client(base_url=srv.url, headers=auth, timeout=30)
        b.open(url=f"{srv.url}/console?token={cfg.token}&name=bench", xr=False, page_only=True, width=1400, height=900)
        b.wait_for(expr="window.teleopConsole && window.teleopConsole.stats.fulls > 0")
        with tqdm(total=len(sizes) * changes, desc="graph changes", unit="change", mininterval=1.0) as bar:
            for n in sizes:
                latencies = []
                hub.gather_ms.clear()
                http.put("/api/sgraph", json=grid_graph(n).to_dict()).raise_for_status()
                b.wait_for(expr=f"Object.keys(teleopConsole.model.nodes).length >= {n}", ms=60000, timeout=70)
                for k in range(1, changes + 1):
                    doc = grid_graph(n, extra_frontiers=k).to_dict()
                    http.put("/api/sgraph", json=doc).raise_for_status()
                    changed = time.time() * 1e3
                    newest = f"f{math.ceil(n / 10) + k - 1}"
                    drawn = b.wait_for(expr=f"teleopConsole.drawnAt('{newest}')", ms=20000, timeout=30)["value"]
                    latencies.append(drawn - changed)
                    bar.update(1)
                    time.sleep(0.05)
                frames = _js(b, "teleopConsole.measureFrames(3000)")
                gather = percentiles(list(hub.gather_ms), (50, 95))
                per_size[n] = {"latency": percentiles(latencies, (50, 95, 99)), "frames": frames, "gather": gather}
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
    if out_dir is not None:
        _plot(per_size, Path(out_dir))
    return results


def _plot(per_size: dict, out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    sizes = sorted(per_size)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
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
    fig.tight_layout()
    fig.savefig(out_dir / "console.png", dpi=110)
    plt.close(fig)
