"""The runs as the tables of latency.md."""

from __future__ import annotations

from teleop_benchmarks.latency.analyse import FREEZE_S
from teleop_benchmarks.latency.plots import STAGE_ORDER


def _fmt(p: dict) -> str:
    return f"{p['p50']:.1f} / {p['p95']:.1f} / {p['p99']:.1f} (n={p['n']})" if p["n"] else "-"


def _main_table(results: list[dict]) -> list[str]:
    """Glass-to-glass, control, data channel, pedal, rates and CPU, a row a run."""
    lines = [
        "| run | glass-to-glass p50 / p95 / p99 ms | frame ready -> photon p50 | motion-to-photon p50 | "
        "sample -> actuator p99 | data channel p95 | pedal -> base p50 | fps camera / delivered | CPU % |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        cpu = ", ".join(f"{k} {v:.0f}" for k, v in r["cpu_percent"].items())
        lines.append(
            f"| {r['name']} | {_fmt(r['glass_to_glass_ms'])} | {r['frame_ready_to_photon_ms']['p50']:.1f} | "
            f"{r['motion_to_photon_ms']['p50']:.0f} | {r['control_ms']['arrived_to_applied']['p99']:.2f} | "
            f"{r['data_channel_one_way_ms']['p95']:.1f} | {r['pedal_to_base_command_ms']['p50']:.2f} | "
            f"{r['camera_fps']:.1f} / {r['delivered_fps']:.1f} | {cpu} |"
        )
    return lines


def _motion_tables(results: list[dict]) -> list[str]:
    """Motion-to-photon by its parts, and the ghost beside it where the page drew one."""
    lines = [
        "",
        "Motion-to-photon, its parts (p50 ms): controller step -> arm moving -> next camera frame -> photon",
        "",
    ]
    lines += ["| run | step -> arm moving | -> next capture | -> photon |", "| --- | --- | --- | --- |"]
    for r in results:
        m = r.get("motion_to_photon_stages_ms", {})
        cells = [
            f"{m[k]['p50']:.0f}" if m.get(k, {}).get("n") else "-"
            for k in ("step_to_arm_moving", "arm_moving_to_next_capture", "capture_to_photon")
        ]
        lines.append(f"| {r['name']} | " + " | ".join(cells) + " |")
    ghosts = [r for r in results if "motion_to_ghost_ms" in r]
    if ghosts:
        lines += [
            "",
            "The gripper's ghost in the headset page (p50 / p95 / p99 ms): controller step -> the XR frame "
            "that drew the ghost there, beside motion-to-photon from the same steps; and the XR frame's "
            "own time -> its ghost drawn",
            "",
            "| run | motion-to-ghost | motion-to-photon | XR frame -> ghost drawn | in the first XR frame "
            "after the step | XR frames/s |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for r in ghosts:
            first, n = r["ghost_in_next_xr_frame"]
            lines.append(
                f"| {r['name']} | {_fmt(r['motion_to_ghost_ms'])} | {_fmt(r['motion_to_photon_ms'])} | "
                f"{_fmt(r['ghost_frame_to_drawn_ms'])} | {first} of {n} | {r['xr_fps']:.1f} |"
            )
    return lines


def _arm_table(results: list[dict]) -> list[str]:
    """The arm's way: step -> moving, arrived -> applied, to the Spot API."""
    lines = [
        "",
        "The arm's way (p50 / p95 / p99 ms): controller step -> the arm setting off in the sim; sample "
        "arrived -> applied (in-process: in the actuators; over the Spot API: the robot accepted the "
        "trajectory); commanded -> the Spot API received it; a sample arrived at the server -> the "
        "robot got the arm command it led to (from the server's loop, or with --control-process from "
        "the process); of that, with --control-process, the server's own part (arrived -> in shared memory; "
        "with --pose-link the link's); a sample made in the client -> its arm command (one clock: the client "
        "runs on this machine)",
        "",
        "| run | step -> arm moving | arrived -> applied | commanded -> Spot API received "
        "| sample arrived -> robot received | sample arrived -> in shared memory | control tick "
        "| sample made -> arm command |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        c = r["control_ms"]
        cells = [
            _fmt(c[k]) if k in c else "-"
            for k in ("commanded_to_spot_api_received", "arm_arrived_to_robot_received", "arrived_to_shared_memory")
        ]
        lines.append(
            f"| {r['name']} | {_fmt(r['motion_to_photon_stages_ms']['step_to_arm_moving'])} | "
            f"{_fmt(c['arrived_to_applied'])} | {' | '.join(cells)} | {_fmt(r['control_tick_ms'])} | "
            f"{_fmt(c['created_to_commanded']) if 'created_to_commanded' in c else '-'} |"
        )
    over_dds = [r for r in results if "base_commanded_to_robot_received" in r["control_ms"]]
    if over_dds:
        lines += [
            "",
            "Over DDS (p50 / p95 / p99 ms): a pedal frame -> its base command -> the first cmd_vel "
            "`teleop sim ros2` got after it; each trajectory its arm's controller took <- the newest "
            "controller sample commanded before it; a sample arrived at the server -> its arm command "
            "sent (in the server's loop, or with --control-process in the control process) -> the "
            "robot's controller took it; of that, with --control-process, the server's own part (arrived -> "
            "in shared memory)",
            "",
            "| run | pedal -> base command | base command -> robot received | arm command -> robot received "
            "| sample arrived -> arm command | sample arrived -> robot received | sample arrived -> in shared memory |",
            "| --- | --- | --- | --- | --- | --- | --- |",
        ]
        for r in over_dds:
            c = r["control_ms"]
            lines.append(
                f"| {r['name']} | {_fmt(r['pedal_to_base_command_ms'])} | "
                f"{_fmt(c['base_commanded_to_robot_received'])} | {_fmt(c['arm_commanded_to_robot_received'])} | "
                f"{_fmt(c['arrived_to_commanded'])} | {_fmt(c['arm_arrived_to_robot_received'])} | "
                f"{_fmt(c['arrived_to_shared_memory'])} |"
            )
    return lines


def _network_table(results: list[dict]) -> list[str]:
    """Runs over the test network: freezes, holds and what the link adapted to."""
    lines: list[str] = []
    networked = [r for r in results if "network" in r]
    if networked:
        lines += [
            "",
            "Over the test network (relay-only through coturn, the robot's uplink impaired; a freeze is a gap "
            f"of more than {FREEZE_S * 1e3:.0f} ms between shown frames)",
            "",
            "| run | link | g2g p50 / p95 ms | fps delivered | freezes (longest ms) | false holds | "
            "outage -> hold ms | sample -> actuator p99 | data channel p95 | sent kbit/s | adapted to |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for r in networked:
            net, g = r["network"], r["glass_to_glass_ms"]
            a = net.get("adaptation") or {}
            adapted = f"{a.get('target_kbps', '-')} kbit/s, {a.get('fps', '-')} fps x{a.get('scale', 1)}" if a else "-"
            hold = f"{net['hold_after_outage_ms']:.0f}" if net["hold_after_outage_ms"] is not None else "-"
            longest = f"{net['longest_freeze_ms']:.0f}" if net["longest_freeze_ms"] is not None else "-"
            lines.append(
                f"| {r['name']} | {net['summary']} | {g['p50']:.0f} / {g['p95']:.0f} | {r['delivered_fps']:.1f} | "
                f"{net['freezes']} ({longest}) | {net['false_holds']} | {hold} | "
                f"{r['control_ms']['arrived_to_applied']['p99']:.2f} | {r['data_channel_one_way_ms']['p95']:.0f} | "
                f"{r['encoded_kbit_per_s']:.0f} | {adapted} |"
            )
    return lines


def _audio_and_record_tables(results: list[dict]) -> list[str]:
    """Mouth-to-ear each way, and the record's bytes a minute."""
    lines: list[str] = []
    heard = [r for r in results if "mouth_to_ear_ms" in r]
    if heard:
        lines += [
            "",
            "Two-way audio (`--audio`): mouth-to-ear one way (p50 / p95 / p99 ms), each direction",
            "",
            "| run | robot -> page | page -> robot |",
            "| --- | --- | --- |",
        ]
        for r in heard:
            m = r["mouth_to_ear_ms"]
            lines.append(f"| {r['name']} | {_fmt(m['robot_to_page'])} | {_fmt(m['page_to_robot'])} |")
    recorded = [r for r in results if "record_bytes_per_min" in r]
    if recorded:
        lines += ["", "The record (`--record`): bytes written per minute", "", "| run | MB / min |", "| --- | --- |"]
        lines += [f"| {r['name']} | {r['record_bytes_per_min'] / 1e6:.1f} |" for r in recorded]
    return lines


def _picture_table(results: list[dict]) -> list[str]:
    """How close the decoded picture is to the one sent, beside how late it is."""
    measured = [r for r in results if "picture" in r]
    if not measured:
        return []
    lines = [
        "",
        "The picture (the decoded luma against the one sent, inside the image circles; p50 / p5, the worst twentieth)",
        "",
        "| run | PSNR dB | SSIM | frames compared | glass-to-glass p50 ms | sent kbit/s |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in measured:
        p, s = r["picture"]["psnr_db"], r["picture"]["ssim"]
        lines.append(
            f"| {r['name']} | {p['p50']:.1f} / {p['p5']:.1f} | {s['p50']:.3f} / {s['p5']:.3f} | "
            f"{r['picture']['frames']} | {r['glass_to_glass_ms']['p50']:.0f} | {r['encoded_kbit_per_s']:.0f} |"
        )
    still = [r for r in measured if "readability" in r["picture"]]
    if still:
        lines += [
            "",
            "Standing still (the label board 1 m from the left eye): how soon the picture is first sharp "
            "(a kept frame at SSIM >= 0.97) and sharp for good (every kept frame from then on), and the "
            "smallest stroke on the board the decoded picture keeps legible (letters about 7 strokes tall), "
            "beside the smallest the render shows",
            "",
            "| run | first sharp s | sharp for good s | legible stroke mm | letters mm | rendered stroke mm | frames |",
            "| --- | --- | --- | --- | --- | --- | --- |",
        ]
        for r in still:
            p, rd = r["picture"], r["picture"]["readability"]
            lines.append(
                f"| {r['name']} | {_num(p['first_sharp_s'], 2)} | {_num(p['sharp_after_s'], 2)} | "
                f"{_num(rd['smallest_legible_stroke_mm'], 1)} | {_num(rd['smallest_legible_letter_mm'], 0)} | "
                f"{_num(rd['smallest_rendered_stroke_mm'], 1)} | "
                f"{rd['frames']} |"
            )
    return lines


def _num(v, digits: int) -> str:
    return "never" if v is None else f"{v:.{digits}f}"


def _stage_table(results: list[dict]) -> list[str]:
    """Each stage's p50, a column a stage."""
    lines = ["", "Stages (p50 ms):", ""]
    names = sorted({k for r in results for k in r["stages_ms"]}, key=lambda k: STAGE_ORDER.index(k))
    lines.append("| run | " + " | ".join(names) + " |")
    lines.append("| --- |" + " --- |" * len(names))
    for r in results:
        vals = [
            f"{r['stages_ms'][k]['p50']:.1f}" if k in r["stages_ms"] and r["stages_ms"][k]["n"] else "-" for k in names
        ]
        lines.append(f"| {r['name']} | " + " | ".join(vals) + " |")
    return lines


def report(results: list[dict]) -> str:
    lines = _main_table(results)
    for part in (_picture_table, _motion_tables, _arm_table, _network_table, _audio_and_record_tables, _stage_table):
        lines += part(results)
    return "\n".join(lines) + "\n"
