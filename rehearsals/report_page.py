"""The mission's report page (report.html), from a report's figures: the rehearsal's
and the replay's alike.

Every text in it that came from elsewhere (the autonomy's reasons, an external S-graph
system's labels) is escaped: the page shows it, never runs it.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path


def html_escape(value) -> str:
    return html.escape(str(value), quote=True)


def write_html(report: dict, out: Path) -> None:
    """The readable page: summary, hazards, bottles, time per level, faults, the map, the
    timeline. Every text from elsewhere (the autonomy's reasons, an external S-graph
    system's labels) is escaped: the page shows it, never runs it."""
    e = html_escape
    rows = "".join(
        f"<tr><td>{h['time']:.1f} s</td><td>{e(h['event'])}</td><td>{e(h['reason'])}</td>"
        f"<td>{e(h['commander'])}</td><td>{e(h['level'])}</td></tr>"
        for h in report["handovers"]
    )
    hz = "".join(
        f"<li><b>{e(k)}</b> ({e(v['label'])}): {e(v['status'])}</li>" for k, v in report["hazards_found"].items()
    )
    tries = report.get("grasp_attempts", {})
    box = "".join(
        f"<li>{e(k)}: {'in the box' if v else 'not in the box'}"
        f"{f' ({tries[k]} grasp attempts)' if tries.get(k, 1) > 1 else ''}</li>"
        for k, v in report["bottles_in_box"].items()
    )
    lv = "".join(f"<li>{e(k)}: {v:.0f} s</li>" for k, v in report["time_per_level_s"].items())
    faults = (
        "".join(f"<li>{e(k)}: {e(json.dumps(v))}</li>" for k, v in report["fault_results"].items()) or "<li>none</li>"
    )
    g2g = (report["latency"]["glass_to_glass_ms"] or {}).get("p50")
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>Mission report: drug lab</title>
<style>body{{font:14px system-ui,sans-serif;margin:24px;max-width:1100px}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:3px 8px;text-align:left}} .cols{{display:flex;gap:32px}}
img{{max-width:100%;border:1px solid #ccc}}</style></head><body>
<h1>Mission report: the drug lab</h1>
<p>{report["duration_s"]:.0f} s, {report["distance_driven_m"]:.1f} m driven, graph: {report["graph"]["places"]} places,
{report["graph"]["objects"]} objects. Safety events: {len(report["safety_events"])}; brief link holds:
{len(report.get("link_holds", []))}; commander conflicts:
{report["commander_conflicts"]}; faults injected: {e(", ".join(report["faults_injected"])) or "none"}.
Glass-to-glass p50: {"none measured" if g2g is None or not math.isfinite(g2g) else f"{g2g:.0f} ms"}.</p>
<div class="cols"><div><h2>Hazards found</h2><ul>{hz}</ul><h2>Bottles</h2><ul>{box}</ul></div>
<div><h2>Time under each level</h2><ul>{lv}</ul><h2>Faults</h2><ul>{faults}</ul></div></div>
<h2>Map</h2><img src="map.png" alt="the graph over the lab">
<h2>Timeline of authority</h2><table><tr><th>time</th><th>event</th><th>reason</th><th>commander</th><th>level</th></tr>
{rows}</table></body></html>"""
    (out / "report.html").write_text(page)
