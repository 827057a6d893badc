"""The video follows the link: bitrate from the receiver's reports, then rate and size.

aiortc acts on REMB only (the receiver's delay-based estimate) and has no loss-based
control, so a link that drops packets without first queueing them (a cellular link's
radio losses, a shaper that drops at its tail) is never answered. Here the encoder's
target is the lower of the receiver's estimate and a loss-based rate driven by the
RTCP receiver reports, as in Google congestion control: above 10 % loss the rate falls
by half the loss, below 2 % it grows by 8 % a report, in between it holds.

The ladder then chooses what to spend the bits on: fewer frames a second first, then a
smaller picture, before the encoder is starved into blocks. Going down is immediate;
going up waits until the rate has stayed above the next rung's threshold with margin
for a while, so the picture does not flap.
"""

from __future__ import annotations

import time
from dataclasses import dataclass


@dataclass(frozen=True)
class Rung:
    """One step of the ladder: at or above `min_bps`, send `fps` frames of `scale`."""

    min_bps: float
    fps: float
    scale: float  # of the full stereo frame's width and height


#: Thresholds are bits per second of the full 2 x 960 x 960 stream; other sizes scale them
#: by their pixel count.
LADDER = (Rung(2.0e6, 30, 1.0), Rung(1.3e6, 20, 1.0), Rung(0.9e6, 15, 0.75), Rung(0.0, 10, 0.5))
FULL_PIXELS = 2 * 960 * 960
UP_MARGIN = 1.25  # the rate must exceed the next rung's threshold by this much ...
UP_HOLD = 2.0  # ... for this many seconds before the picture steps up
#: s between cuts on NACKed loss: the NACKs for what was queued before a cut go on
#: coming for a queue's length and a round trip after it; cutting on them again would
#: take the rate far under the cap.
NACK_CUT_EVERY = 1.0
THROUGH_BACKOFF = 0.85  # a cut on NACKed loss goes this far below what got through
#: After a cut on NACKed loss the encoder sends nothing while the queue that overflowed
#: drains (how long it is, from how late the NACKs came), at most this long: frames sent
#: into a full queue lose their tails, the keyframe that ends the freeze with them.
DRAIN_MAX = 0.4  # s


@dataclass
class LinkReport:
    """What the receiver last said about the stream."""

    fraction_lost: float = 0.0
    rtt_ms: float | None = None
    packets_lost: int = 0
    at: float = 0.0  # monotonic time of the report


class RateController:
    """The encoder's target bitrate: min(receiver estimate, loss-based rate), in bounds."""

    def __init__(self, start: int, minimum: int, maximum: int):
        self.minimum, self.maximum = int(minimum), int(maximum)
        self.estimate = int(start)  # the receiver's (REMB), or the start until it speaks
        self.loss_based = float(start)
        self.report = LinkReport()
        self.changes = 0
        self.base_rtt_ms: float | None = None  # the least round trip seen: the link without a queue
        self.drain_until = -float("inf")
        self.drains = 0
        self._nack_cut_at = -float("inf")

    @property
    def target(self) -> int:
        return int(max(self.minimum, min(self.estimate, self.loss_based, self.maximum)))

    def on_estimate(self, bps: float) -> None:
        """The receiver's delay-based estimate (aiortc sets it from REMB)."""
        before = self.target
        self.estimate = int(max(self.minimum, min(bps, self.maximum)))
        self.changes += self.target != before

    def on_report(self, fraction_lost: float, rtt_ms: float | None, packets_lost: int = 0, now: float | None = None):
        """One RTCP receiver report for the stream."""
        now = time.monotonic() if now is None else now
        before = self.target
        loss = min(max(float(fraction_lost), 0.0), 1.0)
        if loss > 0.10:
            self.loss_based = max(self.minimum, self.loss_based * (1.0 - 0.5 * loss))
        elif loss < 0.02:
            # Grow from what is being sent, never far beyond what the receiver can take.
            self.loss_based = min(self.maximum, max(self.loss_based, self.minimum) * 1.08, self.estimate * 1.5)
        self.report = LinkReport(loss, rtt_ms, packets_lost, now)
        if rtt_ms is not None and (self.base_rtt_ms is None or rtt_ms < self.base_rtt_ms):
            self.base_rtt_ms = float(rtt_ms)
        self.changes += self.target != before

    def on_nacks(
        self,
        fraction_lost: float,
        now: float | None = None,
        sent_bps: float | None = None,
        nack_age: float | None = None,
    ) -> None:
        """Loss seen from the receiver's NACKs over the last moment (sooner than its
        reports): only ever lowers the rate, at most once a second, and leaves it below
        what got through (`sent_bps` less the loss, and 15 % under that, as Google
        congestion control backs off from the received rate): a link that drops half the
        packets carries half the rate, and a queue full behind it must drain.

        `nack_age` is how old the newest packet NACKed was when its NACK came: beyond
        the link's least round trip that is the queue the packet waited behind: the
        encoder pauses that long (at most `DRAIN_MAX`) so it empties before the next
        picture goes in."""
        now = time.monotonic() if now is None else now
        queue = None if nack_age is None else nack_age - (self.base_rtt_ms or 0.0) / 1e3
        if fraction_lost <= 0.10:
            return
        before = self.target
        loss = min(fraction_lost, 1.0)
        through = THROUGH_BACKOFF * sent_bps * (1.0 - loss) if sent_bps else None
        if now - self._nack_cut_at < NACK_CUT_EVERY:
            # The same overflow seen again: only what got through, known better now
            # (the same figure, never compounding), may lower the rate further.
            if through is not None and through < self.loss_based:
                self.loss_based = max(self.minimum, through)
                self.changes += self.target != before
            return
        cut = min(self.loss_based, self.target) * (1.0 - 0.5 * loss)
        if through is not None:
            cut = min(cut, through)
        self.loss_based = max(self.minimum, cut)
        self._nack_cut_at = now
        self.changes += self.target != before
        if queue is not None and queue > 0.0:
            self.drain_until = now + min(queue, DRAIN_MAX)
            self.drains += 1

    def draining(self, now: float | None = None) -> bool:
        """Whether the encoder should send nothing now (a queue is draining)."""
        return (time.monotonic() if now is None else now) < self.drain_until


class QualityLadder:
    """Frame rate and picture size for a bitrate, with hysteresis upward."""

    def __init__(self, full_fps: float, pixels: int, ladder: tuple[Rung, ...] = LADDER):
        factor = pixels / FULL_PIXELS
        self.rungs = [
            Rung(r.min_bps * factor, min(r.fps, full_fps), r.scale) for r in sorted(ladder, key=lambda r: -r.min_bps)
        ]
        self.index = 0  # the best rung: the start bitrate is trusted until told otherwise
        self._above_since: float | None = None
        self.steps = 0

    @property
    def rung(self) -> Rung:
        return self.rungs[self.index]

    def update(self, bps: float, now: float | None = None) -> Rung:
        now = time.monotonic() if now is None else now
        best = next(i for i, r in enumerate(self.rungs) if bps >= r.min_bps)
        if best > self.index:  # worse: at once
            self.index, self._above_since = best, None
            self.steps += 1
        elif best < self.index:
            up = self.rungs[self.index - 1]
            if bps >= up.min_bps * UP_MARGIN:
                if self._above_since is None:
                    self._above_since = now
                elif now - self._above_since >= UP_HOLD:
                    self.index -= 1
                    self._above_since = now  # the next rung's wait starts now
                    self.steps += 1
            else:
                self._above_since = None
        else:
            self._above_since = None
        return self.rung


def link_quality(loss: float, rtt_ms: float | None, bps: float, minimum: float) -> str:
    """ "good", "fair" or "poor", as the HUD shows it."""
    rtt = rtt_ms or 0.0
    if loss > 0.05 or rtt > 300 or bps <= minimum * 1.05:
        return "poor"
    if loss > 0.01 or rtt > 120:
        return "fair"
    return "good"
