"""`teleop pedal ...`: emulate a pedal on a pty, calibrate an operator, watch the output."""

from __future__ import annotations

import sys
import time
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser(
        "pedal",
        help="the serial foot pedal: emulator, calibration, monitor",
        description="Emulate the pedal on a pseudo-terminal, calibrate an operator, or watch the "
        "velocity a pedal produces.",
    )
    ps = p.add_subparsers(dest="pedal_command", required=True, metavar="ACTION")
    em = ps.add_parser("emulate", help="open a pseudo-terminal that speaks the pedal protocol; prints its path")
    from pedal.emulator import PROFILES

    em.add_argument(
        "--profile", choices=sorted(PROFILES), default="neutral", help="scripted stance over time (default neutral)"
    )
    em.add_argument(
        "--keyboard",
        action="store_true",
        help="drive it from the keyboard: w/s lean toes/heels, a/d turn, space neutral, x step off, q quit",
    )
    from pedal.emulator import default_link

    em.add_argument(
        "--link",
        default=str(default_link()),
        help="stable symlink to the pty (default: in the user's own runtime folder, not world-writable /tmp)",
    )
    em.add_argument("--rate", type=float, default=100.0, help="frames per second")
    em.add_argument("--seconds", type=float, default=None, help="stop after this long")
    em.set_defaults(func=_emulate)
    cal = ps.add_parser("calibrate", help="walk an operator through calibration and save it")
    cal.add_argument("--device", default="/tmp/teleop-pedal", help="serial port, pty path or pyserial URL")
    cal.add_argument("--operator", required=True, help="whose calibration this is")
    cal.add_argument("--dir", default=None, help="where calibrations are kept (default ~/.config/teleop/pedal)")
    cal.add_argument("--yes", action="store_true", help="do not wait for Enter between phases")
    cal.set_defaults(func=_calibrate)
    mon = ps.add_parser("monitor", help="print the mapped body velocity from a pedal")
    mon.add_argument("--device", default="/tmp/teleop-pedal")
    mon.add_argument("--operator", default=None, help="use this operator's calibration")
    mon.add_argument("--seconds", type=float, default=None)
    mon.set_defaults(func=_monitor)


def _emulate(args) -> int:
    from pedal.emulator import PROFILES, PedalEmulator, stance

    emu = PedalEmulator(PROFILES[args.profile], rate_hz=args.rate, link=args.link).start()
    print(f"pedal emulator on {emu.device}; point the server at {emu.path}", flush=True)
    t0 = time.time()
    try:
        if args.keyboard:
            _keyboard(emu, stance)
        else:
            while args.seconds is None or time.time() - t0 < args.seconds:
                time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
    return 0


def _keyboard(emu, stance) -> None:
    import termios
    import tty

    fd = sys.stdin.fileno()
    old = termios.tcgetattr(fd)
    lean, turn, present = 0.0, 0.0, True
    print("w/s: lean toes/heels, a/d: turn, space: neutral, x: step off/on, q: quit", flush=True)
    try:
        tty.setcbreak(fd)
        while True:
            emu.override = stance(lean, turn, present)
            c = sys.stdin.read(1)
            if c == "q":
                break
            lean = {"w": min(1.0, lean + 0.25), "s": max(-1.0, lean - 0.25), " ": 0.0}.get(c, lean)
            turn = {"a": min(1.0, turn + 0.25), "d": max(-1.0, turn - 0.25), " ": 0.0}.get(c, turn)
            present = (not present) if c == "x" else present
            print(
                f"\rlean {lean:+.2f}  turn {turn:+.2f}  {'on' if present else 'off'} the plate   ", end="", flush=True
            )
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def _calibrate(args) -> int:
    from pedal.calibration import DEFAULT_DIR, calibrate, calibration_path
    from pedal.reader import PedalReader

    reader = PedalReader(args.device).start()
    try:
        if not reader.connected.wait(3.0):
            print(f"no pedal on {args.device}: {reader.stats.last_error}", file=sys.stderr)
            return 1

        def prompt(phase, text):
            print(f"[{phase}] {text}", flush=True)
            if not args.yes:
                input("  press Enter when ready ")

        cal = calibrate(reader, args.operator, prompt)
    except RuntimeError as e:
        print(f"calibration failed: {e}", file=sys.stderr)
        return 1
    finally:
        reader.stop()
    path = calibration_path(args.operator, Path(args.dir) if args.dir else DEFAULT_DIR)
    cal.save(path)
    print(f"saved {path}")
    return 0


def _monitor(args) -> int:
    from pedal.calibration import calibration_path
    from pedal.mapping import Calibration, MappingConfig, sample_to_velocity
    from pedal.reader import PedalReader

    cal = Calibration.load(calibration_path(args.operator)) if args.operator else Calibration.default()
    cfg = MappingConfig()
    reader = PedalReader(args.device).start()
    t0 = time.time()
    try:
        while args.seconds is None or time.time() - t0 < args.seconds:
            time.sleep(0.1)
            s, age = reader.latest()
            v, w = sample_to_velocity(s, age, cal, cfg)
            print(
                f"v_x {v:+.2f} m/s  yaw {w:+.2f} rad/s  age {age * 1e3:6.0f} ms  "
                f"frames {reader.stats.frames} bad {reader.stats.bad_frames}",
                flush=True,
            )
    except KeyboardInterrupt:
        pass
    finally:
        reader.stop()
    return 0
