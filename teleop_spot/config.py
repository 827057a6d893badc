"""What the Spot backend is told (`--robot-option`), and the robot's credentials, which
come from the environment or a prompt and never from an option or a file."""

from __future__ import annotations

import getpass
import os
import sys
from dataclasses import dataclass

USERNAME_VAR, PASSWORD_VAR = "SPOT_USERNAME", "SPOT_PASSWORD"


@dataclass(frozen=True)
class SpotConfig:
    """`teleop serve --robot spot --robot-option hostname=...`; credentials come from
    SPOT_USERNAME / SPOT_PASSWORD or a prompt, never from here."""

    hostname: str = ""
    port: int = 0  # 0: the robot's standard secure port
    ca: str = ""  # a CA to trust besides Boston Dynamics' own (the sim's, say)
    client_name: str = "teleop"
    serial: str = ""  # the robot's serial number, pinned: another robot at this address is refused
    estop_timeout: float = 5.0  # s without a check-in: the robot settles, then cuts power
    time_sync_every: float = 1.0  # s between time-sync updates: a robot clock that jumps is caught in seconds
    command_rate_hz: float = 25.0  # base commands renewed, and anything unsent sent, at least this often
    # A new arm target is sent when it comes (the IK's target changed), at most this often:
    # the arm's wait for the next send is then this, not a whole command period.
    arm_rate_hz: float = 100.0
    state_rate_hz: float = 50.0
    arm_lookahead: float = 0.12  # s: each arm trajectory reaches the newest target in this time


def credentials() -> tuple[str, str]:
    """From the environment, else asked for on the terminal; never logged."""
    user, password = os.environ.get(USERNAME_VAR), os.environ.get(PASSWORD_VAR)
    if user and password:
        return user, password
    if not sys.stdin.isatty():
        raise ValueError(f"set {USERNAME_VAR} and {PASSWORD_VAR} for the Spot (no terminal to ask on)")
    return input("Spot username: "), getpass.getpass("Spot password: ")
