"""The mission's report, the rehearsal's and the replay's alike: its figures from the
authority timeline (time under each level, safety events and brief link holds) and its
files (report.json, the map, report.html).

Every text in the page that came from elsewhere (the autonomy's reasons, an external
S-graph system's labels) is escaped: the page shows it, never runs it.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np


def time_per_level(entries: list[dict], t_end: float) -> dict:
    """Seconds under each level of autonomy (and held), from the accepted authority entries."""
    out: dict[str, float] = {}
    last_t, mode = None, "hold"
    for e in entries:
        if e.get("kind") != "authority" or not e.get("accepted"):
            continue
        if last_t is not None:
            out[mode] = out.get(mode, 0.0) + e["time"] - last_t
        c, lvl = e["commander"], e["level"]
        mode = "level 4 (operator)" if c == "operator" else (f"level {lvl} (autonomy)" if c == "autonomy" else "hold")
        last_t = e["time"]
    if last_t is not None:
        out[mode] = out.get(mode, 0.0) + t_end - last_t
    return out


def safety_and_link_holds(handovers: list, long_loss_after: float) -> tuple[list, list]:
    """E-stops, long losses and links lost for good are safety events; a heartbeat lost
    and back within the long-loss time is a link hold: the robot held, then went on."""
    safety, holds = [], []
    for i, h in enumerate(handovers):
        if h["event"] in ("estop", "long_loss"):
            safety.append(h)
        elif h["event"] == "operator_lost":
            back = next((b for b in handovers[i + 1 :] if b["event"] in ("operator_back", "long_loss")), None)
            if back is not None and back["event"] == "operator_back" and back["time"] - h["time"] < long_loss_after:
                holds.append({"time": h["time"], "held_s": back["time"] - h["time"], "source": h["source"]})
            elif back is None:
                safety.append(h)
    return safety, holds


def mission_figures(cfg, runtime, mlog, status, robot, t0, timeline_path, bottle_in_box, t_over) -> dict:
    """The rehearsal's report: the timeline up to the end, the graph, the trail, the
    server's status and what the rehearsal's ground truth knew (the bottles in the box)."""
    from sgraph_link.timeline import Timeline

    entries = [e for e in Timeline.load(timeline_path) if e["time"] <= t_over]
    auto = runtime.authority.autonomy
    g = auto.graph
    t_end = t_over
    trail = np.array([(x, y) for x, y, _ in mlog.trail]) if mlog.trail else np.zeros((0, 2))
    distance = float(np.sum(np.linalg.norm(np.diff(trail, axis=0), axis=1))) if len(trail) > 1 else 0.0
    handovers = [
        {
            "time": e["time"] - t0,
            "event": e["event"],
            "source": e["source"],
            "reason": e["reason"],
            "commander": e["commander"],
            "level": e["level"],
        }
        for e in entries
        if e.get("kind") == "authority" and e.get("accepted")
    ]
    refused = [e for e in entries if e.get("kind") == "authority" and not e.get("accepted")]
    hazards = {
        o: {"label": g.node(o)["label"], "status": g.node(o)["status"], "position": g.node(o)["position"]}
        for o in g.nodes("object")
        if g.node(o)["label"] in ("bottle", "person", "chemical_container")
    }
    safety, holds = safety_and_link_holds(handovers, cfg.long_loss_after)
    # The operator's page: the session that showed the most frames (a fault may have
    # reconnected it, and a console or a watcher shows none).
    sessions = sorted(status.get("sessions", {}).values(), key=lambda s: s.get("frames", 0), reverse=True)
    latency = {
        "glass_to_glass_ms": sessions[0]["glass_to_glass_ms"] if sessions else None,
        "pose_one_way_ms": sessions[0]["pose_one_way_ms"] if sessions else None,
        "control": {k: status["control"][k] for k in ("arrival_to_command_ms", "tick_ms")},
    }
    return {
        "mission": "drug-lab",
        "robot": cfg.robot,
        "duration_s": t_end - t0,
        "faults_injected": list(cfg.faults),
        "grasp_attempts": dict(mlog.grasp_attempts),
        "fault_results": mlog.faults,
        "hazards_found": hazards,
        "bottles_in_box": {b: bool(bottle_in_box(robot, b)) for b in ("bottle_1", "bottle_2")},
        "handovers": handovers,
        "refused_events": len(refused),
        "safety_events": safety,
        "link_holds": holds,
        "network_stalls": status["control"]["network_stalls"],
        "commander_conflicts": 0 if all(h["commander"] in ("operator", "autonomy", "nobody") for h in handovers) else 1,
        "distance_driven_m": distance,
        "time_per_level_s": time_per_level(entries, t_end),
        "graph": g.summary(),
        "dropped_samples": dict(status["control"]["rejected"]),
        "latency": latency,
        "spot_api": spot_api_figures(runtime.robot) if cfg.robot == "spot" else None,
        "narrative": mlog.events,
    }


def spot_api_figures(robot) -> dict:
    """What went through the Spot API: arm trajectories the robot took, base commands it
    refused as late, and its fault at the end (None: none)."""
    return {
        "arm_trajectories_taken": len(robot.arm_applied),
        "expired_base_commands": robot.expired_commands,
        "fault": robot.fault(),
    }


def write_report(report: dict, auto, trail: list, out: Path) -> None:
    """report.json, the map with the robot's trail (its poses, x and y first), and report.html."""
    from sgraph_link.draw import draw

    (out / "report.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    trail = [(p[0], p[1]) for p in trail]
    draw(auto.graph, auto.recorder.map, out / "map.png", title="Mission: the graph over the lab", trail=trail)
    write_html(report, out)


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
