"""The video follows the link: bitrate from the receiver's reports, then rate and size.

aiortc acts on REMB only (the receiver's delay-based estimate) and has no loss-based
control, so a link that drops packets without first queueing them (a cellular link's
radio losses, a shaper that drops at its tail) is never answered. Here the encoder's
target is the lower of the receiver's estimate and a loss-based rate driven by the
RTCP receiver reports, as in Google congestion control: above 10 % loss the rate falls
by half the loss, below 2 % it grows by 8 % a report, in between it holds.
Where the receiver sends transport-wide feedback, the sender also reads from it a link
that has slowed, within a frame of the drop, and holds the rate under what the link
carries, before its queue overflows (`on_delivery`); a receiver that sends that feedback
sends no REMB (Chromium), and the sender then keeps the estimate REMB would have given
from the same arrivals.

The ladder then chooses what to spend the bits on: fewer frames a second first, then a
smaller picture, before the encoder is starved into blocks. Going down is immediate;
going up waits until the rate has stayed above the next rung's threshold with margin
for a while, so the picture does not flap.
"""

from __future__ import annotations

import time
from collections.abc import Callable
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
PROBE_REFUSED = 5.0  # s: a rung tried on room the target did not show, given up this soon, was refused
PROBE_HOLD_MAX = 32.0  # s: the longest wait before trying again
#: s between cuts on NACKed loss: the NACKs for what was queued before a cut go on
#: coming for a queue's length and a round trip after it; cutting on them again would
#: take the rate far under the cap.
NACK_CUT_EVERY = 1.0
THROUGH_BACKOFF = 0.85  # a cut on NACKed loss goes this far below what got through
#: After a cut on NACKed loss the encoder sends nothing while the queue that overflowed
#: drains (how long it is, from how late the NACKs came), at most this long: frames sent
#: into a full queue lose their tails, the keyframe that ends the freeze with them.
DRAIN_MAX = 0.4  # s
#: Transport-wide feedback (teleop_webrtc.transport_feedback) says the link carries less
#: than is sent when a queue this long (s) builds behind it ...
QUEUE_BUILDING = 0.06
SQUEEZED_READINGS = 2  # ... in this many readings in a row: then the rate is held ...
CAPACITY_SHARE = 0.9  # ... this far under what the link carries ...
CAPACITY_HOLD = 3.0  # ... until no queue has built for this long (s) ...
QUEUE_KEPT = 0.03  # ... and the encoder pauses until the queue is down to this (s),
QUEUE_LIMIT = 0.1  # and after that sends no frame into a queue longer than this (s).
#: The estimate kept from the feedback where no REMB comes (Chromium's own rules for
#: REMB, from the rate it receives): it grows by this much a second ...
ESTIMATE_GROWTH = 1.08
RECEIVED_HEADROOM = 1.5  # ... to at most this times what the receiver got, and 10 kbit/s,
OVERUSE_BACKOFF = 0.85  # ... and falls to this share of it when a queue builds,
OVERUSE_EVERY = 0.5  # at most this often (s).
#: Sending under this share of its target, with nothing lost or queued, the encoder is
#: limited by the picture, not by the link.
APP_LIMITED_SHARE = 0.6
#: The receiver's lower estimate is passed over while the sender's own reading of the
#: link is this fresh (s) and has shown no queue for this long (s).
FEEDBACK_FRESH = 1.0
QUEUE_SEEN = 1.0
#: A receiver's estimate this near what is sent, or above, is what it got (Google
#: congestion control starts from that, and falls to 0.85 of it on a queue).
RECEIVED_ALL = 0.9
RECEIVED_WINDOW_AFTER_DRAIN = 0.5  # s after a drain before what arrives tells the rate again


@dataclass
class LinkReport:
    """What the receiver last said about the stream."""

    fraction_lost: float = 0.0
    rtt_ms: float | None = None
    packets_lost: int = 0
    at: float = 0.0  # monotonic time of the report


class RateController:
    """The encoder's target bitrate: min(receiver estimate, loss-based rate, what the
    link carries while it is squeezed), in bounds."""

    def __init__(self, start: int, minimum: int, maximum: int):
        self.minimum, self.maximum = int(minimum), int(maximum)
        #: The receiver's (REMB), or kept from its transport-wide feedback where it sends
        #: no REMB; the start until either speaks.
        self.estimate = int(start)
        self.loss_based = float(start)
        self.report = LinkReport()
        self.changes = 0
        self.base_rtt_ms: float | None = None  # the least round trip seen: the link without a queue
        self.drain_until = -float("inf")
        self.drains = 0
        self._nack_cut_at = -float("inf")
        self.remb_seen = False
        self.capacity_cap: float | None = None  # under what the link carries, while it is squeezed
        self.capacity_cuts = 0
        self._squeezed = 0
        self._queue_at = -float("inf")
        self._read_at = -float("inf")  # the feedback's latest reading of the link
        self._capacity_drain_at = -float("inf")
        #: How long a packet sent at a given time would queue (transport_feedback's
        #: `DeliveryWatch.queue`), where the receiver sends transport-wide feedback.
        self.queue_probe: Callable[[float], float | None] | None = None
        self._held_since: float | None = None
        self._estimated_at: float | None = None
        self._overuse_at = -float("inf")
        self.sent_bps: float | None = None  # what the encoder has lately sent (on_sent)

    @property
    def target(self) -> int:
        cap = self.maximum if self.capacity_cap is None else self.capacity_cap
        return int(max(self.minimum, min(self.estimate, self.loss_based, cap, self.maximum)))

    def on_estimate(self, bps: float, now: float | None = None) -> None:
        """The receiver's delay-based estimate (aiortc sets it from REMB). A receiver's
        estimate follows what it gets, so while the encoder sends well under its target
        and nothing is lost (the picture needs few bits) a lower one says nothing of the
        link, and the estimate stays where it is: a still scene keeps the rate it may use
        the moment it moves. So too where the sender reads the link itself from the
        transport-wide feedback (the same arrivals, with the link's rate from packet
        pairs) and it has shown no queue lately, nor loss; and so too one about as high as
        what is sent: the receiver got all of it (a receiver's first estimate is what it
        got), while one that sees the link's queue grow says less than it got."""
        now = time.monotonic() if now is None else now
        before = self.target
        self.remb_seen = True
        bps = int(max(self.minimum, min(bps, self.maximum)))
        clear = self.report.fraction_lost <= 0.02 and self.capacity_cap is None
        unqueued = clear and now - self._read_at < FEEDBACK_FRESH and now - self._queue_at > QUEUE_SEEN
        got_all = clear and self.sent_bps is not None and bps >= RECEIVED_ALL * self.sent_bps
        if bps >= self.estimate or not (self.app_limited() or unqueued or got_all):
            self.estimate = bps
        self.changes += self.target != before

    def on_sent(self, bps: float) -> None:
        """What the encoder has lately sent, bits a second (the session's statistics)."""
        self.sent_bps = float(bps)

    def app_limited(self) -> bool:
        """The encoder sends well under its target and the link shows no loss nor queue:
        what the receiver gets is what the picture needs, not what the link carries."""
        if self.sent_bps is None or self.sent_bps >= APP_LIMITED_SHARE * self.target:
            return False
        return self.report.fraction_lost <= 0.02 and self.capacity_cap is None

    def on_delivery(
        self,
        capacity_bps: float | None,
        queue_s: float | None,
        send_bps: float,
        now: float | None = None,
        received_bps: float | None = None,
    ) -> None:
        """One reading of the receiver's transport-wide feedback: what the link carries
        and how long a packet sent now would queue.

        A queue building while more is sent than the link carries is a link that has
        slowed: the rate goes under what it carries at once, and the encoder pauses
        until the queue is short, before it overflows and loses the frames that follow.
        (Two readings in a row, so that one late burst of arrivals on a busy receiver
        does not pass for it, unless the queue is already twice as long.) The rate then
        follows what the link carries, and no frame goes into a queue longer than
        `QUEUE_LIMIT`, until no queue has built for `CAPACITY_HOLD`.

        Without REMB, `received_bps` (what the receiver got lately) keeps the estimate
        (`_estimate_from_arrivals`)."""
        now = time.monotonic() if now is None else now
        before = self.target
        if not self.remb_seen and received_bps is not None:
            self._estimate_from_arrivals(received_bps, queue_s, now)
        self._read_at = now
        if capacity_bps is None or queue_s is None:
            self._squeezed = 0
        else:
            if queue_s > QUEUE_BUILDING:
                self._queue_at = now
            squeezed = queue_s > QUEUE_BUILDING and send_bps > capacity_bps
            self._squeezed = self._squeezed + 1 if squeezed else 0
            if squeezed and queue_s > 2 * QUEUE_BUILDING:
                self._squeezed = max(self._squeezed, SQUEEZED_READINGS)  # too long to wait for
            if self._squeezed >= SQUEEZED_READINGS or self.capacity_cap is not None:
                if self.capacity_cap is None:
                    self.capacity_cuts += 1
                self.capacity_cap = max(float(self.minimum), CAPACITY_SHARE * capacity_bps)
            if self._squeezed >= SQUEEZED_READINGS and now - self._capacity_drain_at >= NACK_CUT_EVERY:
                self._capacity_drain_at = now
                if queue_s > QUEUE_KEPT and now >= self.drain_until:
                    self.drain_until = now + min(queue_s - QUEUE_KEPT, DRAIN_MAX)
                    self.drains += 1
        if self.capacity_cap is not None and now - self._queue_at > CAPACITY_HOLD:
            self.capacity_cap = None
        self.changes += self.target != before

    def _estimate_from_arrivals(self, received_bps: float, queue_s: float | None, now: float) -> None:
        """What a receiver's REMB would say, kept by the sender: a queue building (told
        where the link is slower than the sender) is the link taking less than is sent,
        and the estimate falls under what got through; otherwise it grows, slowly, and
        never far past what the receiver takes in, so that a picture that needs few bits
        gets few, and a busy receiver is not handed the maximum's worth to decode. While
        the encoder is held (a drain) what arrives says nothing of the link, and the
        estimate waits."""
        last, self._estimated_at = self._estimated_at, now
        if queue_s is not None and queue_s > QUEUE_BUILDING:
            if now - self._overuse_at >= OVERUSE_EVERY:
                self._overuse_at = now
                self.estimate = int(max(self.minimum, min(self.estimate, OVERUSE_BACKOFF * received_bps)))
            return
        if last is None or now - self.drain_until < RECEIVED_WINDOW_AFTER_DRAIN:
            return
        grown = self.estimate * ESTIMATE_GROWTH ** min(now - last, 1.0)
        bound = RECEIVED_HEADROOM * received_bps + 10_000
        if bound < self.estimate and received_bps < APP_LIMITED_SHARE * self.estimate:
            return  # the picture needs less than it may send: that says nothing of the link
        self.estimate = int(max(self.minimum, min(grown, bound, self.maximum)))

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
        picture goes in. Where transport-wide feedback tells the queue of now, that is
        used instead (less `QUEUE_KEPT`): a pause after the queue has drained only
        lengthens the freeze."""
        now = time.monotonic() if now is None else now
        queue = None if nack_age is None else nack_age - (self.base_rtt_ms or 0.0) / 1e3
        told = self._queue_now(now)
        if told is not None:  # the feedback knows the queue of now; the NACK, of its packet
            queue = told - QUEUE_KEPT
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
        """Whether the encoder should send nothing now (a queue is draining): after a
        cut, and while the link is squeezed, as long as its queue is over the limit, but
        never more than `DRAIN_MAX` at a time (a queue that seems not to drain is a
        reading gone wrong, and the picture must go on)."""
        now = time.monotonic() if now is None else now
        if now < self.drain_until:
            return True
        queue = None if self.capacity_cap is None else self._queue_now(now)
        if queue is None or queue <= QUEUE_LIMIT:
            self._held_since = None
            return False
        if self._held_since is None:
            self._held_since = now
        if now - self._held_since > DRAIN_MAX:
            self._held_since = None  # this frame goes out
            return False
        return True

    def _queue_now(self, now: float) -> float | None:
        """The queue as the feedback tells it now, where it does."""
        return None if self.queue_probe is None else self.queue_probe(now)


class QualityLadder:
    """Frame rate and picture size for a bitrate, with hysteresis upward."""

    def __init__(self, full_fps: float, pixels: int, ladder: tuple[Rung, ...] = LADDER):
        factor = pixels / FULL_PIXELS
        rungs = sorted(ladder, key=lambda r: -r.min_bps)
        top = rungs[0]
        if full_fps > top.fps:
            # A faster stream (--fps 60) is a rung of its own above the ladder, for as many
            # more bits as it has frames: where the link has them, the full rate is sent.
            rungs.insert(0, Rung(top.min_bps * full_fps / top.fps, full_fps, top.scale))
        self.rungs = [Rung(r.min_bps * factor, min(r.fps, full_fps), r.scale) for r in rungs]
        self.index = 0  # the best rung: the start bitrate is trusted until told otherwise
        self._above_since: float | None = None
        self.steps = 0
        self.probe_hold = UP_HOLD  # how long a picture with room waits before trying the rung above
        self._probed_at: float | None = None

    @property
    def rung(self) -> Rung:
        return self.rungs[self.index]

    def update(self, bps: float, now: float | None = None, link_bound: bool = True) -> Rung:
        """The rung for a target of `bps`. `link_bound`: the link is what holds the target
        there (the encoder uses what it is given, or the link loses or queues). A target
        that is low only because the picture needs few bits (a still scene, or a picture
        the ladder already made small and slow: the estimate follows what the receiver
        gets) is not a poor link: it steps nothing down, and after `probe_hold` of it the
        picture tries the rung above; a try the link then refuses within `PROBE_REFUSED`
        doubles the wait before the next (up to `PROBE_HOLD_MAX`)."""
        now = time.monotonic() if now is None else now
        best = next(i for i, r in enumerate(self.rungs) if bps >= r.min_bps)
        if not link_bound:
            if self.index > 0 and best >= self.index:  # room the target does not show: try it
                self._above_since = now if self._above_since is None else self._above_since
                if now - self._above_since >= self.probe_hold:
                    self._step_up(now, probe=True)
            else:
                self._climb(bps, best, now)
        elif best > self.index:  # worse: at once
            if self._probed_at is not None and now - self._probed_at < PROBE_REFUSED:
                self.probe_hold = min(2 * self.probe_hold, PROBE_HOLD_MAX)
            self.index, self._above_since, self._probed_at = best, None, None
            self.steps += 1
        else:
            self._climb(bps, best, now)
        if self._probed_at is not None and now - self._probed_at >= PROBE_REFUSED:
            self._probed_at = None  # the link took it
        return self.rung

    def _climb(self, bps: float, best: int, now: float) -> None:
        """Up one rung once the target has stayed above it, with margin, for `UP_HOLD`."""
        if best < self.index and bps >= self.rungs[self.index - 1].min_bps * UP_MARGIN:
            if self._above_since is None:
                self._above_since = now
            elif now - self._above_since >= UP_HOLD:
                self._step_up(now, probe=False)
        else:
            self._above_since = None

    def _step_up(self, now: float, probe: bool) -> None:
        self.index -= 1
        self._above_since = now  # the next rung's wait starts now
        self.steps += 1
        self._probed_at = now if probe else None


#: The encoder is held by its target (not by what the picture needs) once it sends this
#: share of it.
TARGET_BINDS = 0.7


#: s from a stream's first frame in which only loss or a queue says the link is poor: the
#: receiver's estimate starts from nothing, and the first keyframe alone fills any target.
SETTLING = 3.0


def link_bound(
    target: float, sent_bps: float | None, loss: float, rate: RateController, now: float, since_start: float = 1e9
) -> bool:
    """Whether the link, not the picture, holds the target where it is: the encoder sends
    about what it may, or the link loses packets, queues them or is being drained. Before
    anything is known of what is sent, or while the stream settles, only the loss and the
    queue say so."""
    if loss > 0.02 or rate.capacity_cap is not None or now < rate.drain_until + 1.0:
        return True
    return since_start >= SETTLING and sent_bps is not None and sent_bps >= TARGET_BINDS * target


def link_quality(loss: float, rtt_ms: float | None, bps: float, minimum: float, sent_bps: float | None = None) -> str:
    """ "good", "fair" or "poor", as the HUD shows it. A target at the minimum is a
    starved encoder only where it sends about that much (`sent_bps`): a still picture
    that needs a fraction of it keeps the estimate there on a perfect link too."""
    rtt = rtt_ms or 0.0
    starved = bps <= minimum * 1.05 and (sent_bps is None or sent_bps >= 0.5 * bps)
    if loss > 0.05 or rtt > 300 or starved:
        return "poor"
    if loss > 0.01 or rtt > 120:
        return "fair"
    return "good"
