"""The runs as PNGs: each stage's share of glass-to-glass, and each link's frames and holds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from teleop_benchmarks.latency.analyse import FREEZE_S
from teleop_core.figures import figure

STAGE_ORDER = [
    "render",
    "remap",
    "convert",
    "queue",
    "encode",
    "network_decode",
    "network_jitter_buffer",
    "decode",
    "present",
]


def network_plots(results: list[dict], out_dir: Path) -> None:
    """One picture per link profile: glass-to-glass over the run and the gaps between
    shown frames, ours beside plain aiortc, the outage shaded."""

    by_profile: dict[str, list[dict]] = {}
    for r in results:
        if "network" in r:
            by_profile.setdefault(r["network"]["profile"], []).append(r)
    for name, runs in by_profile.items():
        with figure(out_dir / f"network_{name}.png", 2, 1, figsize=(9, 6), sharex=True) as (fig, (top, bottom)):
            for r in runs:
                doc = json.loads((out_dir / "raw" / f"{r['name']}.json").read_text())["raw"]
                cols = doc["frame_columns"]
                rows = sorted(
                    (x[cols.index("presented")], (x[cols.index("presented")] - x[cols.index("capture")]) * 1e3)
                    for x in doc["frames"]
                    if x[cols.index("presented")] is not None
                )
                if not rows:
                    continue
                t0 = rows[0][0]
                label = "ours" if r["spec"]["pipeline"] == "low-latency" else "plain aiortc"
                label += f" ({r['spec']['client']})"
                top.plot([t - t0 for t, _ in rows], [g for _, g in rows], ".", ms=2, label=label)
                gaps = r["network"]["frame_gaps_s"]
                bottom.plot([t - t0 for t, _ in gaps], [g * 1e3 for _, g in gaps], ".", ms=3, label=label)
                outage = r["network"]["outage"]
                if outage:
                    for ax in (top, bottom):
                        ax.axvspan(outage[0] - t0, outage[1] - t0, color="red", alpha=0.08)
            top.set_ylabel("glass-to-glass (ms)")
            top.set_yscale("log")
            top.set_title(f"Over the test network: {name} ({runs[0]['network']['summary']})")
            top.legend(fontsize=7)
            bottom.axhline(FREEZE_S * 1e3, color="grey", lw=0.6, ls="--")
            bottom.set_ylabel("gap between shown frames (ms)")
            bottom.set_xlabel("s into the run")
            for ax in (top, bottom):
                ax.grid(alpha=0.3)


def stage_plots(results: list[dict], out_dir: Path) -> None:
    import matplotlib

    raw_dir = out_dir / "raw"
    with figure(out_dir / "latency_distribution.png", figsize=(9, 4.8)) as (fig, ax):
        data, labels = [], []
        for r in results:
            doc = json.loads((raw_dir / f"{r['name']}.json").read_text())["raw"]
            cols = doc["frame_columns"]
            g = [
                (x[cols.index("presented")] - x[cols.index("capture")]) * 1e3
                for x in doc["frames"]
                if x[cols.index("presented")] is not None
            ]
            if g:
                data.append(g)
                labels.append(r["name"].replace("-h264", "\nh264"))
        if data:
            ax.boxplot(data, showfliers=False)
            ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
        ax.set_ylabel("glass-to-glass (ms)")
        ax.set_title("Glass-to-glass latency, sim running (boxes: p25-p75, whiskers 1.5 IQR)")
        ax.grid(axis="y", alpha=0.3)

    with figure(out_dir / "latency_stages.png", figsize=(9, 4.8)) as (fig, ax):
        bottoms = np.zeros(len(results))
        colours = matplotlib.colormaps["tab10"]
        for i, stage in enumerate(STAGE_ORDER):
            vals = np.array(
                [
                    r["stages_ms"].get(stage, {}).get("p50", np.nan) if r["stages_ms"].get(stage, {}).get("n") else 0.0
                    for r in results
                ],
                float,
            )
            vals = np.nan_to_num(vals)
            if not vals.any():
                continue
            ax.bar(range(len(results)), vals, bottom=bottoms, label=stage, color=colours(i % 10))
            bottoms += vals
        ax.set_xticks(range(len(results)), [r["name"].replace("-h264", "\nh264") for r in results], fontsize=7)
        ax.set_ylabel("ms (median per stage)")
        ax.set_title("Where glass-to-glass goes")
        ax.legend(fontsize=7, ncol=2)

    ghosts = [r for r in results if r.get("motion_to_ghost_ms", {}).get("n")]
    if ghosts:
        with figure(out_dir / "motion_to_ghost.png", figsize=(7, 4.2)) as (fig, ax):
            x = np.arange(len(ghosts))
            for k, (key, label) in enumerate((("motion_to_ghost_ms", "ghost"), ("motion_to_photon_ms", "video"))):
                p50 = np.array([r[key]["p50"] if r[key]["n"] else np.nan for r in ghosts])
                p95 = np.array([r[key]["p95"] if r[key]["n"] else np.nan for r in ghosts])
                ax.bar(x + (k - 0.5) * 0.38, p50, 0.38, yerr=[np.zeros_like(p50), p95 - p50], capsize=4, label=label)
            ax.axhline(1000 / 72, color="k", ls="--", lw=1, label="one headset frame (72 Hz)")
            ax.set_xticks(x, [r["name"].replace("-h264", "\nh264") for r in ghosts], fontsize=7)
            ax.set_ylabel("controller step -> shown (ms): p50, bar to p95")
            ax.set_title("Motion-to-ghost against motion-to-photon")
            ax.legend(fontsize=8)
            ax.grid(axis="y", alpha=0.3)


def picture_plot(results: list[dict], out_dir: Path) -> None:
    """The picture against what it cost and how late it was: SSIM p50 (the bar down to its
    p5) against the bitrate sent, and against glass-to-glass p50, a point a run."""
    measured = [r for r in results if "picture" in r]
    if not measured:
        return
    with figure(out_dir / "latency_picture.png", 1, 2, figsize=(10, 4)) as (fig, (by_rate, by_delay)):
        for r in measured:
            s = r["picture"]["ssim"]
            below = [[s["p50"] - s["p5"]], [0.0]]
            x_rate, x_delay = r["encoded_kbit_per_s"], r["glass_to_glass_ms"]["p50"]
            head, _, tail = r["name"].partition("-h264")
            extra = tail.split("@", 1)[-1].split("-", 1)[1:]  # what follows the rate: -still, -net-..., -spot-api
            label = head + ("-" + extra[0] if extra else "")
            by_rate.errorbar([x_rate], [s["p50"]], yerr=below, fmt="o", capsize=3, label=label)
            by_delay.errorbar([x_delay], [s["p50"]], yerr=below, fmt="o", capsize=3, label=label)
        by_rate.set_xlabel("sent (kbit/s)")
        by_delay.set_xlabel("glass-to-glass p50 (ms)")
        for ax in (by_rate, by_delay):
            ax.set_ylabel("SSIM p50 (bar: to p5)")
            ax.grid(alpha=0.3)
        by_rate.legend(fontsize=8)
        fig.suptitle("The picture the operator reads: decoded luma against the one sent")


def control_plot(results: list[dict], out_dir: Path) -> None:
    """To a robot outside the server (DDS, the Spot API): each sample's arrival -> its arm
    command, the server's loop beside the control process; and the process's runs split at
    shared memory (the server's part, the process's)."""
    runs = [r for r in results if "arm_arrived_to_robot_received" in r["control_ms"]]
    if not runs:
        return
    raw_dir = out_dir / "raw"
    with figure(out_dir / "control_process.png", 1, 2, figsize=(11, 4.2)) as (fig, (left, right)):
        for r in runs:
            doc = json.loads((raw_dir / f"{r['name']}.json").read_text())["raw"]
            d = np.sort([(c - a) * 1e3 for _, a, c in doc["control"]])
            if len(d):
                left.plot(d, np.arange(1, len(d) + 1) / len(d), label=r["name"].split("-ours-")[0] + _short(r))
            pairs = [(a, o) for a, o in doc.get("control_offered", []) if o is not None]
            if pairs:
                offered = dict(pairs)
                server = np.sort([(o - a) * 1e3 for a, o in pairs])
                process = np.sort([(c - offered[a]) * 1e3 for _, a, c in doc["control"] if a in offered])
                who = r["name"].split("-ours-")[0] + _short(r)
                right.plot(
                    server, np.arange(1, len(server) + 1) / len(server), label=f"{who}: arrived -> shared memory"
                )
                right.plot(
                    process, np.arange(1, len(process) + 1) / len(process), label=f"{who}: -> arm command", ls="--"
                )
        for ax, title in (
            (left, "sample arrived -> arm command sent"),
            (right, "with the control process: the server's part, the process's"),
        ):
            ax.axvline(2.0, color="k", lw=0.8, ls=":", label="goal: p99 <= 2 ms")
            ax.axhline(0.99, color="grey", lw=0.6)
            ax.set_xscale("log")
            ax.set_xlabel("ms")
            ax.set_ylabel("fraction of samples")
            ax.set_title(title, fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)


def _short(r: dict) -> str:
    if "pose-link" in r["name"]:
        return ": control process, pose link"
    return ": control process" if "control-process" in r["name"] else ": the server's loop"
