"""Command-line flags that each set one field of a configuration dataclass: the flag's
default, type and (for a yes/no field) its action come from the field itself, so the
command line never restates what the configuration says; a flag whose default differs
says so, and why, where it is declared."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from typing import Any

_UNSET: Any = object()


@dataclass(frozen=True)
class Flag:
    """`--name` sets the field at `path` ("control.heartbeat_timeout") of the configuration,
    in units `scale` times smaller than the field's (Mbit/s for bits/s: 1e6)."""

    name: str
    path: str
    help: str
    choices: tuple | None = None
    metavar: str | None = None
    scale: float = 1.0
    type: Any = None  # needed only where the field's default is None
    default: Any = _UNSET  # only where the command line differs from the configuration

    def field_default(self, config: object) -> Any:
        value = config
        for part in self.path.split("."):
            value = getattr(value, part)
        return value

    def add(self, parser: argparse.ArgumentParser, config: object) -> None:
        default = self.field_default(config) if self.default is _UNSET else self.default
        dest = self.name.removeprefix("--").replace("-", "_")
        if isinstance(default, bool):  # on by default: --no-NAME turns it off
            action = argparse.BooleanOptionalAction if default else "store_true"
            parser.add_argument(self.name, dest=dest, action=action, default=default, help=self.help)
            return
        kind = self.type or (type(default) if default is not None else str)
        if self.scale != 1.0 and default is not None:
            default, kind = default / self.scale, float
        parser.add_argument(
            self.name, dest=dest, type=kind, default=default, choices=self.choices, metavar=self.metavar, help=self.help
        )

    def apply(self, config: object, args: argparse.Namespace) -> None:
        value = getattr(args, self.name.removeprefix("--").replace("-", "_"))
        if self.scale != 1.0 and value is not None:
            value = type(self.field_default(config))(value * self.scale)
        *parents, last = self.path.split(".")
        target = config
        for part in parents:
            target = getattr(target, part)
        setattr(target, last, value)


def apply_all(flags: tuple[Flag, ...], config: object, args: argparse.Namespace) -> None:
    for flag in flags:
        flag.apply(config, args)


def fields_of(config: object) -> set[str]:
    """Every settable path of a configuration, nested dataclasses included."""
    out = set()
    for f in dataclasses.fields(config):  # type: ignore[arg-type]
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            out |= {f"{f.name}.{p}" for p in fields_of(value)}
        else:
            out.add(f.name)
    return out
