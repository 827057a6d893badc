"""The transport's changes to aiortc and aioice: one object, applied once per process,
refused with a clear message on a version they were not written for."""

import re
import tomllib
from pathlib import Path

import pytest

from teleop_webrtc import patches
from teleop_webrtc.patches import PATCHES, PINNED, AiortcPatches, SenderSettings, UnsupportedVersion

ROOT = Path(__file__).resolve().parent.parent


def _versions(**changed):
    return lambda name: changed.get(name, PINNED[name])


def test_a_changed_aiortc_is_refused_with_what_to_do():
    with pytest.raises(UnsupportedVersion) as e:
        patches.check_versions(_versions(aiortc="1.17.0"))
    message = str(e.value)
    assert "aiortc==1.16.0" in message and "aiortc 1.17.0" in message
    assert "aioice 0" not in message and "aioice==" not in message  # only what differs is named
    assert "pip install -e ." in message


def test_a_changed_aioice_is_refused_before_anything_is_changed():
    from aiortc.rtcdtlstransport import RTCCertificate

    before = RTCCertificate._create_ssl_context
    fresh = AiortcPatches(version_of=_versions(aioice="0.16.0"))
    with pytest.raises(UnsupportedVersion, match=r"aioice 0\.16\.0"):
        fresh.for_sender(SenderSettings())
    with pytest.raises(UnsupportedVersion):
        fresh.for_receiver()
    assert fresh.applied == ()
    assert RTCCertificate._create_ssl_context is before


def test_the_installed_versions_are_the_pinned_ones():
    patches.check_versions()
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = dict(re.fullmatch(r"([\w-]+)==([\w.]+)", d).groups() for d in deps if "==" in d)
    assert {name: pins.get(name) for name in PINNED} == PINNED


def test_each_change_is_applied_once_however_often_it_is_asked_for():
    from aiortc.rtcdtlstransport import RTCCertificate

    for _ in range(3):
        PATCHES.for_sender(SenderSettings(transport_feedback=True, zero_playout_delay=True))
        PATCHES.for_receiver()
    assert len(PATCHES.applied) == len(set(PATCHES.applied))
    assert {"dtls 1.2", "careful resends", "marker release", "transport-cc", "playout delay"} <= set(PATCHES.applied)
    wrapped = RTCCertificate._create_ssl_context.__wrapped__
    assert not hasattr(wrapped, "__wrapped__")  # one layer: the cap is not stacked


def test_a_setting_changes_again_where_a_change_does_not():
    from aiortc.codecs import HEADER_EXTENSIONS

    from teleop_webrtc.aiortc_defaults import PLAYOUT_DELAY_URI

    def offered() -> bool:
        return any(e.uri == PLAYOUT_DELAY_URI for e in HEADER_EXTENSIONS["video"])

    PATCHES.zero_playout_delay(True)
    assert offered()
    PATCHES.zero_playout_delay(False)
    assert not offered()
    PATCHES.zero_playout_delay(True)
    assert offered()
