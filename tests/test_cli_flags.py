"""`teleop serve`'s flags take their defaults from the configuration they set: the command
line cannot drift from `ServerConfig`."""

import argparse
import dataclasses
from dataclasses import dataclass, field

import pytest

from teleop_server import serve_cli
from teleop_server.cli_flags import Flag, fields_of
from teleop_server.config import ServerConfig
from teleop_server.serve_flags import FLAGS


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    serve_cli.add_parser(parser.add_subparsers(dest="cmd"))
    return parser


def test_no_flag_given_is_the_configurations_own_default_but_where_a_flag_says_otherwise():
    cfg = serve_cli.config_from_args(_parser().parse_args(["serve"]))
    default = ServerConfig()
    changed = {f.name: f.field_default(cfg) for f in FLAGS if f.field_default(cfg) != f.field_default(default)}
    assert changed == {"--autonomy": "builtin"}  # the one flag that declares it differs, and why


def test_every_flag_names_a_field_there_is():
    assert {f.path for f in FLAGS} <= fields_of(ServerConfig())


@dataclass
class _Inner:
    rate: float = 2.0
    bits: int = 3_000_000


@dataclass
class _Outer:
    on: bool = False
    inner: _Inner = field(default_factory=_Inner)


OWN = (
    Flag("--on", "on", "a yes/no field"),
    Flag("--rate", "inner.rate", "a nested field"),
    Flag("--mbits", "inner.bits", "in other units", scale=1e6),
)


def _parse(config, *argv):
    p = argparse.ArgumentParser()
    for f in OWN:
        f.add(p, config)
    args = p.parse_args(list(argv))
    out = dataclasses.replace(config, inner=dataclasses.replace(config.inner))
    for f in OWN:
        f.apply(out, args)
    return out


def test_a_changed_default_in_the_configuration_is_the_flags_new_default():
    assert _parse(_Outer()) == _Outer()
    changed = _Outer(inner=_Inner(rate=7.5, bits=1_000_000))
    assert _parse(changed) == changed  # no flag restates the old 2.0 or 3 Mbit/s


def test_flags_set_their_fields_in_the_fields_units():
    out = _parse(_Outer(), "--on", "--rate", "4", "--mbits", "2.5")
    assert out.on is True and out.inner.rate == 4.0 and out.inner.bits == 2_500_000


def test_a_setting_the_configuration_refuses_is_refused_from_the_command_line():
    with pytest.raises(ValueError, match="fps"):
        serve_cli.config_from_args(_parser().parse_args(["serve", "--fps", "500"]))
