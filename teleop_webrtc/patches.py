"""Every change this stack makes to aiortc and aioice, as one object applied once per
process (`PATCHES`).

The changes reach into private parts of aiortc 1.16.0 and aioice 0.15.1 (name-mangled
attributes included). Another version may have moved any of them, and a change that
half-applies fails far from its cause, so the first change checks the installed
versions against the ones the changes were written for and refuses to go on with a
clear message when they differ. Each change is applied at most once; what is only a
setting (offer an extension or not, the encoders' bitrates, which encoders) may be
set again by each server or client the process makes.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Callable
from dataclasses import dataclass

#: The versions the changes were written against (pyproject.toml pins the same).
PINNED = {"aiortc": "1.16.0", "aioice": "0.15.1"}


class UnsupportedVersion(RuntimeError):
    """aiortc or aioice is not the version the stack's changes to them were written for."""


def check_versions(version_of: Callable[[str], str] = importlib.metadata.version) -> None:
    """Raise `UnsupportedVersion` naming each package whose installed version is not pinned."""
    found = {name: version_of(name) for name in PINNED}
    wrong = {name: v for name, v in found.items() if v != PINNED[name]}
    if wrong:
        have = ", ".join(f"{n} {v}" for n, v in wrong.items())
        want = ", ".join(f"{n}=={PINNED[n]}" for n in wrong)
        raise UnsupportedVersion(
            f"teleop_webrtc changes private parts of aiortc and aioice and was written for {want}; "
            f"this environment has {have}. Install the pinned versions (pip install -e .) "
            "or port teleop_webrtc's changes to the new version first."
        )


@dataclass(frozen=True)
class BitrateLimits:
    """Start, minimum and maximum bitrate of a video encoder, bits per second."""

    start: int  # bits/s before the receiver's first estimate (REMB)
    minimum: int
    maximum: int


@dataclass(frozen=True)
class SenderSettings:
    """What a server's side asks of the transport (teleop_server's runtime fills it in)."""

    loopback_ice: bool = False
    zero_playout_delay: bool = False
    transport_feedback: bool = False
    bitrates: tuple[tuple[str, BitrateLimits], ...] = ()  # (codec, its limits)


class AiortcPatches:
    """The changes to aiortc and aioice, each applied once, after the versions are checked."""

    def __init__(self, version_of: Callable[[str], str] = importlib.metadata.version) -> None:
        self._version_of = version_of
        self._applied: list[str] = []
        self._checked = False
        self._feedback_decided = False
        self._original_get_encoder: Callable | None = None

    @property
    def applied(self) -> tuple[str, ...]:
        """The changes applied so far, in order."""
        return tuple(self._applied)

    def _check(self) -> None:
        if not self._checked:
            check_versions(self._version_of)
            self._checked = True

    def _once(self, name: str, install: Callable[[], None]) -> None:
        self._check()
        if name not in self._applied:
            install()
            self._applied.append(name)

    # The changes, one by one (each idempotent).
    def cap_dtls(self) -> None:
        from teleop_webrtc import aiortc_defaults

        self._once("dtls 1.2", aiortc_defaults.cap_dtls_at_1_2)

    def offer_loopback(self) -> None:
        from teleop_webrtc import aiortc_defaults

        self._once("loopback ice", aiortc_defaults.offer_loopback_candidates)

    def resend_with_care(self) -> None:
        from teleop_webrtc import careful_resend

        self._once("careful resends", careful_resend.resend_with_care)

    def release_on_marker(self) -> None:
        from teleop_webrtc import marker_release

        self._once("marker release", marker_release.release_video_frames_on_marker)

    def zero_playout_delay(self, enabled: bool) -> None:
        """Offer min = max = 0 playout delay on video (or stop offering it)."""
        from teleop_webrtc import aiortc_defaults

        self._once("playout delay", aiortc_defaults.carry_zero_playout_delay)
        aiortc_defaults.offer_zero_playout_delay(enabled)

    def transport_feedback(self, enabled: bool) -> None:
        """Offer transport-wide feedback on video (or stop offering it); read and send it."""
        from teleop_webrtc import transport_cc

        self._once("transport-cc", transport_cc.handle_transport_feedback)
        transport_cc.offer_transport_feedback(enabled)
        self._feedback_decided = True

    def set_bitrate(self, codec: str, limits: BitrateLimits) -> None:
        """aiortc's encoder bitrates for `codec` (a setting: module constants)."""
        from teleop_webrtc import aiortc_defaults

        self._check()
        aiortc_defaults.set_video_bitrate(codec, limits)

    def use_encoders(self, make: Callable[[Callable], Callable]) -> None:
        """aiortc's senders get their encoders from `make(aiortc's own get_encoder)`."""
        import aiortc.codecs as codecs
        import aiortc.rtcrtpsender as sender

        self._check()
        if self._original_get_encoder is None:
            self._original_get_encoder = codecs.get_encoder
        sender.get_encoder = make(self._original_get_encoder)  # type: ignore[assignment]

    # The two sides.
    def for_sender(self, settings: SenderSettings) -> None:
        """A server's side: DTLS 1.2, careful resends, its settings."""
        self.cap_dtls()
        self.resend_with_care()
        if settings.loopback_ice:
            self.offer_loopback()
        self.zero_playout_delay(settings.zero_playout_delay)
        self.transport_feedback(settings.transport_feedback)
        for codec, limits in settings.bitrates:
            self.set_bitrate(codec, limits)

    def for_receiver(self) -> None:
        """A client's side: DTLS 1.2, frames at their marker, transport-wide feedback sent
        (offered unless a server in this process already decided)."""
        self.cap_dtls()
        self.release_on_marker()
        if not self._feedback_decided:
            self.transport_feedback(True)


PATCHES = AiortcPatches()
