"""Which hardware backends exist, by kind and name: one line each.

Adding hardware is one new module (a class with a `Config` dataclass and a
`from_config` constructor) plus one line below. Targets are "module:Class" strings,
imported only when chosen, so this layer imports no backend and `teleop --help`
loads no simulator or SDK.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

ROBOT, CAMERA, INPUT, MICROPHONE, SPEAKER = "robot", "camera", "input", "microphone", "speaker"

# One line per backend.
# fmt: off
_BACKENDS: dict[str, dict[str, Any]] = {
    ROBOT: {
        "sim": "sim.robot:SimRobot",
        "spot": "teleop_spot.robot:SpotRobot",
        "ros2": "teleop_ros2.robot:Ros2Robot",
    },
    CAMERA: {
        "sim": "sim.camera:SimStereoCamera",
        "test-pattern": "teleop_cameras.test_pattern:TestPatternCamera",
        "v4l2": "teleop_cameras.usb_stereo:V4L2PairCamera",
        "sbs": "teleop_cameras.usb_stereo:SideBySideCamera",
        "file": "teleop_cameras.usb_stereo:FileStereoCamera",
        "ros2": "teleop_ros2.camera:Ros2StereoCamera",
    },
    INPUT: {
        "pedal": "pedal.device:PedalDevice",
    },
    MICROPHONE: {
        "sim": "sim.microphone:SimMicrophone",
        "test-bursts": "sim.microphone:BurstMicrophone",
    },
    SPEAKER: {
        "sim": "sim.speaker:SimSpeaker",
    },
}
# fmt: on


def names(kind: str) -> list[str]:
    """The registered backends of a kind, sorted."""
    return sorted(_table(kind))


def register(kind: str, name: str, target) -> None:
    """Add a backend at run time: a "module:Class" string or the class itself."""
    _table(kind)[name] = target


def unregister(kind: str, name: str) -> None:
    _table(kind).pop(name, None)


def load(kind: str, name: str) -> Any:
    """The backend's class (its module imported now)."""
    table = _table(kind)
    if name not in table:
        raise ValueError(f"unknown {kind} backend {name!r} (available: {', '.join(sorted(table))})")
    target = table[name]
    if isinstance(target, str):
        module, _, attr = target.partition(":")
        target = getattr(importlib.import_module(module), attr)
    return target


def make_config(cls: Any, options: dict | None = None) -> Any:
    """The backend's `Config` from plain options; an unknown option is a clear error."""
    config_type = cls.Config
    known = {f.name for f in dataclasses.fields(config_type)}
    unknown = sorted(set(options or {}) - known)
    if unknown:
        raise ValueError(f"{cls.__name__} has no option {', '.join(unknown)} (it takes: {', '.join(sorted(known))})")
    return config_type(**(options or {}))


def create(kind: str, name: str, options: dict | None = None, **context):
    """A backend instance: its class, its `Config` from `options`, and what it needs
    from the stack (a camera gets `robot=`, since a sim camera renders the sim robot)."""
    cls = load(kind, name)
    return cls.from_config(make_config(cls, options), **context)


def _table(kind: str) -> dict[str, Any]:
    if kind not in _BACKENDS:
        raise ValueError(f"unknown hardware kind {kind!r} (one of {', '.join(_BACKENDS)})")
    return _BACKENDS[kind]
