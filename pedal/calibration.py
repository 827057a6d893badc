"""Calibration walk-through: neutral stance, full toe/heel lean and foot rotation.

Each phase asks the operator to hold a stance, then records the pedal for a moment;
the extremes of each phase become the operator's ranges, saved per operator.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np

from pedal.mapping import Calibration, balance

PHASES = (
    ("neutral", "Stand relaxed, weight even, feet straight."),
    ("toes", "Lean fully onto your toes and hold."),
    ("heels", "Lean fully onto your heels and hold."),
    ("left", "Turn your feet fully to the left and hold."),
    ("right", "Turn your feet fully to the right and hold."),
)

DEFAULT_DIR = Path.home() / ".config" / "teleop" / "pedal"


OPERATOR_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def calibration_path(operator: str, directory: Path = DEFAULT_DIR) -> Path:
    """The operator's file. A name with other characters is refused, never trimmed: two
    names that differ only in dropped characters would share (and overwrite) one file."""
    if not OPERATOR_NAME.match(operator):
        raise ValueError(f"operator name {operator!r}: use 1-64 letters, digits, '-' or '_'")
    return Path(directory) / f"{operator}.json"


def record(reader, seconds: float, settle: float = 0.3) -> list:
    """Samples the reader receives during `seconds`, after `settle` to let the stance settle."""
    time.sleep(settle)
    seen, out = None, []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        s, age = reader.latest()
        if s is not None and s is not seen and s.present and age < 0.2:
            out.append(s)
            seen = s
        time.sleep(0.005)
    return out


def calibrate(reader, operator: str, prompt, seconds: float = 1.5, settle: float = 0.3) -> Calibration:
    """Walk through PHASES; `prompt(phase, text)` tells the operator (and returns when ready)."""
    got = {}
    for phase, text in PHASES:
        prompt(phase, text)
        samples = record(reader, seconds, settle)
        if len(samples) < 5:
            raise RuntimeError(f"no pedal data during '{phase}': is the operator on the plate and the pedal on?")
        got[phase] = samples
    bal = {k: np.array([balance(s) for s in v]) for k, v in got.items()}
    rot = {k: np.array([s.rotation for s in v], float) for k, v in got.items()}
    cal = Calibration(
        operator=operator,
        balance_neutral=float(np.median(bal["neutral"])),
        balance_toes=float(np.percentile(bal["toes"], 90)),
        balance_heels=float(np.percentile(bal["heels"], 10)),
        rotation_neutral=float(np.median(rot["neutral"])),
        rotation_left=float(np.percentile(rot["left"], 90)),
        rotation_right=float(np.percentile(rot["right"], 10)),
    )
    if not (cal.balance_heels < cal.balance_neutral < cal.balance_toes):
        raise RuntimeError("toe and heel leans were not distinct from neutral; calibrate again")
    if not (cal.rotation_right < cal.rotation_neutral < cal.rotation_left):
        raise RuntimeError("left and right turns were not distinct from neutral; calibrate again")
    return cal
