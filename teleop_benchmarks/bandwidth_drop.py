"""The robot's uplink falls from 8 Mbit/s to 2 (or to 40 % of what is being sent, where
a busy machine sends less, so that the cap bites): how soon the encoder comes
under the cap, and how long the picture freezes, with the receiver's transport-wide
feedback read at the sender and without it (REMB, NACKed loss and receiver reports
alone).

Relay-only through coturn on 127.0.0.1 and the impaired link (netlab), the Python
client as the receiver, a grainy test pattern at 15 frames a second so that the
encoder fills what it is given. Each run: 3 s steady, the drop, 6 s after it (a
quick run: one of each, 2 s and 3 s).
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np

from teleop_core.figures import figure
from teleop_core.stats import percentiles

SECRET = "bandwidth-drop-bench"
STEADY_S, AFTER_S = 3.0, 6.0


def frame_gaps(times: list[float], since: float, until: float) -> list[float]:
    """Gaps between frames shown from `since` to `until`, the edges included: a picture
    that stops coming is one long gap, not none."""
    t = [since] + [w for w in times if since <= w <= until] + [until]
    return list(np.diff(t))


def drop_cap(sent_bps: float, minimum_bps: float) -> float:
    """The cap the link falls to: 2 Mbit/s, or 40 % of what is being sent where a busy
    machine sends less (so that it bites), and above the encoder's minimum."""
    return max(min(2e6, 0.4 * sent_bps), 1.5 * minimum_bps)


def one_run(turn, feedback: bool, seed: int, steady_s: float = STEADY_S, after_s: float = AFTER_S) -> dict:
    """One drop; what the receiver showed and what the sender did, in times from it."""
    from teleop_clients.python_client import TeleopClient
    from teleop_netlab.impaired_link import ImpairedLink
    from teleop_netlab.profiles import profile
    from teleop_server.config import ServerConfig, VideoSettings
    from teleop_server.serve import ServerThread
    from teleop_webrtc import ice

    video = VideoSettings(
        eye_size=480,
        fps=15,
        bitrate_start=4_000_000,
        bitrate_min=300_000,
        bitrate_max=4_000_000,
        transport_feedback=feedback,
    )
    eight = profile("lan").capped(8e6)
    with ImpairedLink(("127.0.0.1", turn.port), eight, seed=seed) as wan:
        settings = ice.IceSettings(
            turn=(f"turn:127.0.0.1:{wan.port}?transport=udp",), secret=SECRET, relay_only=True, page_turn=(turn.url,)
        )
        cfg = ServerConfig(
            http=True,
            host="127.0.0.1",
            port=0,
            loopback_ice=True,
            ice=settings,
            video=video,
            camera="test-pattern",
            camera_options={"eye_size": 480, "fps": 15, "grain": 64},
        )
        with ServerThread(cfg) as srv:

            async def main() -> dict:
                c = TeleopClient(srv.url, srv.config.token)
                await c.connect(timeout=30)
                try:
                    session = next(iter(srv.runtime.sessions.values()))
                    while not (session.link or {}).get("adaptive"):
                        await asyncio.sleep(0.1)
                    await asyncio.sleep(steady_s)
                    sent = session.link["sent_kbps"] * 1e3
                    cap = drop_cap(sent, video.bitrate_min)
                    drop = time.time()
                    wan.set_link(profile("lan").capped(cap))
                    targets = []
                    while time.time() - drop < after_s:
                        targets.append((time.time() - drop, session.rate.target))
                        await asyncio.sleep(0.02)
                    shown = [w - drop for _, w in c.frames if w >= drop - steady_s]
                    return {
                        "cap_bps": cap,
                        "sent_before_bps": sent,
                        "targets": targets,
                        "shown": shown,
                        "overflowed": wan.summary()["up"]["overflowed"],
                        "capacity_cuts": session.rate.capacity_cuts,
                    }
                finally:
                    await c.close()

            result = asyncio.run(main())
    under = next((t for t, bps in result["targets"] if bps <= result["cap_bps"]), None)
    result["under_cap_s"] = under
    result["longest_gap_s"] = max(frame_gaps(result["shown"], 0.0, after_s))
    result["steady_longest_gap_s"] = max(frame_gaps(result["shown"], -steady_s + 0.5, 0.0))
    return result


def _plot(runs: dict[bool, list[dict]], out_dir: Path) -> None:

    with figure(out_dir / "bandwidth_drop.png", 2, 1, figsize=(9, 6), sharex=True) as (fig, (top, bottom)):
        for feedback, colour in ((True, "tab:blue"), (False, "tab:red")):
            label = "transport-wide feedback" if feedback else "without it (REMB, NACKs, reports)"
            r = runs[feedback][0]
            t = np.array(r["shown"])
            top.plot(t[1:], np.diff(t) * 1e3, ".-", color=colour, label=label, markersize=4, linewidth=0.8)
            tt, bps = zip(*r["targets"], strict=True)
            bottom.plot(tt, np.array(bps) / 1e6, color=colour, label=label)
            bottom.axhline(r["cap_bps"] / 1e6, color=colour, linestyle=":", linewidth=0.8)
        top.axhline(500, color="grey", linestyle="--", linewidth=0.8)
        top.set_ylabel("gap before each shown frame (ms)")
        top.legend(loc="upper right")
        bottom.set_ylabel("encoder target (Mbit/s); dotted: the cap")
        bottom.set_xlabel("s from the drop (8 Mbit/s to the cap)")
        for ax in (top, bottom):
            ax.axvline(0, color="black", linewidth=0.8)
            ax.grid(alpha=0.3)
        top.set_title("A bandwidth drop: the first run of each")


def run(quick: bool = False, out_dir: Path | None = None) -> dict:
    """Alternating runs with and without the feedback; figures over the runs."""
    from teleop_netlab.turn_server import TurnServer

    n = 1 if quick else 5
    lengths = (2.0, 3.0) if quick else (STEADY_S, AFTER_S)
    runs: dict[bool, list[dict]] = {True: [], False: []}
    with TurnServer(secret=SECRET) as turn:
        for k in range(n):
            for feedback in (True, False):
                r = one_run(turn, feedback, seed=3 + k, steady_s=lengths[0], after_s=lengths[1])
                runs[feedback].append(r)
                under = "never" if r["under_cap_s"] is None else f"{r['under_cap_s']:.2f} s"
                print(
                    f"run {k + 1}/{n} {'feedback' if feedback else 'without'}: cap {r['cap_bps'] / 1e6:.2f} Mbit/s, "
                    f"under it after {under}, longest gap {r['longest_gap_s'] * 1e3:.0f} ms "
                    f"(steady {r['steady_longest_gap_s'] * 1e3:.0f}), {r['overflowed']} packets overflowed",
                    flush=True,
                )
    results: dict = {"runs_each": n}
    for feedback, name in ((True, "feedback"), (False, "without")):
        rs = runs[feedback]
        for key, values in (
            ("longest_gap_ms", [r["longest_gap_s"] * 1e3 for r in rs]),
            ("under_cap_ms", [r["under_cap_s"] * 1e3 for r in rs if r["under_cap_s"] is not None]),
            ("overflowed_packets", [float(r["overflowed"]) for r in rs]),
        ):
            if values:
                for p, v in percentiles(values).items():
                    results[f"{name}.{key}_{p}"] = v
        results[f"{name}.never_under_cap"] = sum(r["under_cap_s"] is None for r in rs)
    if out_dir is not None:
        _plot(runs, out_dir)
    return results
