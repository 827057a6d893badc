"""`teleop`: the one command-line entry point of the stack.

Each part adds its own subcommands through the `teleop.commands` entry points
(pyproject.toml), and imports its heavy modules only when run, so `teleop --help`
loads no solver, simulator or WebRTC stack.
"""

from __future__ import annotations

import argparse
import os
import sys
from importlib.metadata import entry_points

os.environ.setdefault("MUJOCO_GL", "egl")

COMMAND_GROUP = "teleop.commands"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="teleop",
        description="Immersive teleoperation of a Spot with arm: server, simulator, benchmarks and tools.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    commands = sorted(entry_points(group=COMMAND_GROUP), key=lambda e: e.name)
    if not commands:
        raise SystemExit("teleop: no subcommands are installed (run `make setup`)")
    for entry in commands:
        entry.load()(sub)
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # the command as given (a bench that runs itself again passes it on)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
