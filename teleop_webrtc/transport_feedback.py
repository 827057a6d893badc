"""Transport-wide feedback: which video packets arrived, and when, told to the sender.

A receiver's own estimate (REMB) learns that the link has slowed only as its one-second
window of incoming rate does, and then cuts to 85 % of that window: after a drop from
8 Mbit/s to 2 the queue behind the drop overflows first, and the picture freezes until
what it lost is resent or replaced. With transport-wide feedback
(draft-holmer-rmcat-transport-wide-cc-extensions-01) the receiver tells the sender each
packet's arrival time within tens of milliseconds, and the sender sees the drop in the
first frame sent after it: that frame's packets leave together and arrive spaced by the
rate the link now carries. Chromium sends this feedback where it is negotiated; aiortc
neither sends nor reads it, so both halves are here: the wire format, the receiver's
log of arrivals (`ArrivalLog`) and the sender's reading of them (`DeliveryWatch`).
"""

from __future__ import annotations

import collections
import statistics
from dataclasses import dataclass
from struct import pack, unpack

URI = "http://www.ietf.org/id/draft-holmer-rmcat-transport-wide-cc-extensions-01"
FMT = 15  # RTCP transport-layer feedback (RTPFB, 205), format 15
RTPFB = 205
DELTA_US = 250  # a receive delta's unit
REFERENCE_US = 64_000  # the reference time's unit

#: The receiver sends feedback at most this often (µs): often enough that the sender
#: sees a drop within the first frame after it, at a few dozen bytes a time.
FEEDBACK_INTERVAL_US = 20_000
MOST_PER_FEEDBACK = 1000  # packets one feedback reports (older ones are given up)


@dataclass(frozen=True)
class Feedback:
    """One feedback packet: from `base_seq` on, each packet's arrival (µs on the
    receiver's clock) or None where it did not arrive."""

    base_seq: int
    count: int  # the feedback packet's own counter (wraps at 256)
    arrivals: tuple[int | None, ...]


def build_feedback(sender_ssrc: int, media_ssrc: int, base_seq: int, arrivals, count: int) -> bytes:
    """The RTCP packet that reports `arrivals` (µs, or None: not received) from
    `base_seq` on. At least one packet must have arrived."""
    first = next(a for a in arrivals if a is not None)
    reference = first // REFERENCE_US
    t = reference * REFERENCE_US
    symbols: list[int] = []
    deltas = bytearray()
    for a in arrivals:
        if a is None:
            symbols.append(0)
            continue
        d = round((a - t) / DELTA_US)
        if 0 <= d <= 255:
            symbols.append(1)
            deltas.append(d)
        else:
            d = max(-32768, min(32767, d))
            symbols.append(2)
            deltas += pack("!h", d)
        t += d * DELTA_US
    chunks = bytearray()
    k = 0
    while k < len(symbols):
        run = 1
        while k + run < len(symbols) and symbols[k + run] == symbols[k] and run < 0x1FFF:
            run += 1
        if run >= 7:  # a run-length chunk
            chunks += pack("!H", (symbols[k] << 13) | run)
            k += run
            continue
        part = symbols[k : k + 7]  # a status vector chunk of seven two-bit symbols
        word = 0xC000
        for j, s in enumerate(part):
            word |= s << (12 - 2 * j)
        chunks += pack("!H", word)
        k += len(part)
    fci = pack("!HHL", base_seq & 0xFFFF, len(symbols), ((reference & 0xFFFFFF) << 8) | (count & 0xFF))
    fci += bytes(chunks) + bytes(deltas)
    fci += b"\x00" * (-len(fci) % 4)
    body = pack("!LL", sender_ssrc, media_ssrc) + fci
    return pack("!BBH", 0x80 | FMT, RTPFB, len(body) // 4) + body


def parse_feedback(fci: bytes) -> Feedback:
    """A feedback packet's FCI (what follows the two SSRCs). Raises ValueError on a
    packet that is cut short or uses the reserved symbol."""
    if len(fci) < 8:
        raise ValueError("transport feedback is shorter than its header")
    base, status_count, reference_count = unpack("!HHL", fci[:8])
    reference = reference_count >> 8
    if reference & 0x800000:
        reference -= 1 << 24
    pos, symbols = 8, list[int]()
    while len(symbols) < status_count:
        if pos + 2 > len(fci):
            raise ValueError("transport feedback ends inside its status chunks")
        (chunk,) = unpack("!H", fci[pos : pos + 2])
        pos += 2
        if not chunk & 0x8000:  # run length
            symbols.extend([(chunk >> 13) & 0x3] * (chunk & 0x1FFF))
        elif not chunk & 0x4000:  # fourteen one-bit symbols
            symbols.extend((chunk >> (13 - j)) & 0x1 for j in range(14))
        else:  # seven two-bit symbols
            symbols.extend((chunk >> (12 - 2 * j)) & 0x3 for j in range(7))
    t = reference * REFERENCE_US
    arrivals: list[int | None] = []
    for s in symbols[:status_count]:
        if s == 0:
            arrivals.append(None)
            continue
        if s == 1:
            if pos + 1 > len(fci):
                raise ValueError("transport feedback ends inside its receive deltas")
            t += fci[pos] * DELTA_US
            pos += 1
        elif s == 2:
            if pos + 2 > len(fci):
                raise ValueError("transport feedback ends inside its receive deltas")
            t += unpack("!h", fci[pos : pos + 2])[0] * DELTA_US
            pos += 2
        else:
            raise ValueError("transport feedback uses the reserved status symbol")
        arrivals.append(t)
    return Feedback(base, reference_count & 0xFF, tuple(arrivals))


def _unwrap(seq: int, near: int) -> int:
    """The 64-bit sequence number closest to `near` with `seq` as its low 16 bits."""
    return near + ((seq - near + 0x8000) & 0xFFFF) - 0x8000


class ArrivalLog:
    """The receiver's half: arrivals since the last feedback, and the feedback."""

    def __init__(self, interval_us: int = FEEDBACK_INTERVAL_US):
        self.interval_us = interval_us
        self.arrivals: dict[int, int] = {}  # unwrapped sequence number -> µs
        self.next: int | None = None  # the first not yet reported
        self.highest: int | None = None
        self.sent_at: int | None = None
        self.sent = 0

    def add(self, seq: int, arrival_us: int) -> None:
        s = seq if self.highest is None else _unwrap(seq, self.highest)
        if self.next is None:
            self.next = s
        if s < self.next:
            return  # already reported as not received
        self.arrivals[s] = int(arrival_us)
        self.highest = s if self.highest is None else max(self.highest, s)

    def due(self, now_us: int) -> bool:
        return bool(self.arrivals) and (self.sent_at is None or now_us - self.sent_at >= self.interval_us)

    def take(self, sender_ssrc: int, media_ssrc: int, now_us: int) -> bytes | None:
        """The feedback for everything since the last one (None when nothing came)."""
        if not self.arrivals or self.next is None or self.highest is None:
            return None
        start = max(self.next, self.highest - MOST_PER_FEEDBACK + 1)
        arrivals = [self.arrivals.get(s) for s in range(start, self.highest + 1)]
        self.arrivals.clear()
        self.next = self.highest + 1
        self.sent_at = now_us
        packet = build_feedback(sender_ssrc, media_ssrc, start, arrivals, self.sent)
        self.sent += 1
        return packet


@dataclass(frozen=True)
class DeliveryReading:
    """What one feedback says of the link."""

    capacity_bps: float | None  # what the link carries, from a frame's packets' spacing
    queue_s: float | None  # how long a packet sent now would wait in the link's queue
    send_bps: float  # what was sent over the last second
    #: What the receiver got over the last `RECEIVED_WINDOW` of its arrivals; None until
    #: it has been receiving that long.
    received_bps: float | None = None


#: A pair of packets sent back to back (this close, s) tells the link's rate by how far
#: apart they arrive; a link faster than the sender spreads them no further (an
#: unbounded rate). All such pairs count, so that a receiver that reads packets in
#: bunches (a busy machine) tells mostly unbounded rates, not only its pauses.
PAIR_SENT_WITHIN = 0.0005
PAIR_LONGEST = 0.1  # s apart on arrival: beyond this, a pause, not the link's rate
PAIRS_USED = 9  # the median of the latest this many pairs ...
PAIRS_NEEDED = 5  # ... when at least this many ...
PAIRS_WINDOW = 0.5  # ... arrived within this long of the latest arrival (s)
BASE_WINDOW = 10.0  # s over which the least one-way delay is the link without a queue
SEND_WINDOW = 1.0  # s of sending that `send_bps` averages
RECEIVED_WINDOW = 0.5  # s of arrivals that `received_bps` averages (as a receiver's REMB does)
WIRE_OVERHEAD = 10  # bytes an RTP packet grows by on the wire (the SRTP tag)
MOST_QUEUE = 2.0  # s: a longer wait read from the feedback is a clock's jump, not a queue


class DeliveryWatch:
    """The sender's half: what it sent, and what the feedback says became of it.

    The link's rate comes from pairs of packets of one frame (sent together, microseconds
    apart): behind a slower link they arrive spaced by each one's time on it. The queue
    is the latest packet's one-way delay above the least seen lately, plus what was sent
    after it and has not drained yet at that rate."""

    def __init__(self, history: int = 8192):
        self.history = history
        self.sent: dict[int, tuple[float, int]] = {}  # unwrapped -> (monotonic s, bytes)
        self.next = 0
        self._last: tuple[int, float, float] | None = None  # the last received: seq, sent, arrived
        self._pairs: collections.deque = collections.deque(maxlen=PAIRS_USED)  # (arrived, bps)
        self._base: collections.deque = collections.deque()  # (monotonic s, least one-way delay)
        self._latest: tuple[int, float, float] | None = None  # highest received: seq, sent, delay
        self._arrived: collections.deque = collections.deque()  # (arrived, bytes, seq), latest window
        self._arrived_seqs: set[int] = set()  # those, so that a packet reported twice counts once
        self._arrived_bytes = 0
        self._arrivals_span: tuple[float, float] | None = None  # the first and the latest arrival
        # What `queue` reads, replaced whole by each feedback: the encoder's thread reads
        # them while the network's loop writes them.
        self._base_delay: float | None = None
        self._capacity_now: float | None = None
        self.feedbacks = 0
        self.malformed = 0

    def on_sent(self, size: int, now: float) -> int:
        """A packet is going out: its transport-wide sequence number (16 bits)."""
        seq = self.next
        self.next += 1
        self.sent[seq] = (now, size + WIRE_OVERHEAD)
        self.sent.pop(seq - self.history, None)
        return seq & 0xFFFF

    def send_bps(self, now: float) -> float:
        total = 0
        for seq in range(self.next - 1, max(-1, self.next - self.history) - 1, -1):
            item = self.sent.get(seq)
            if item is None or item[0] < now - SEND_WINDOW:
                break
            total += item[1]
        return total * 8 / SEND_WINDOW

    def on_feedback(self, feedback: Feedback, now: float) -> DeliveryReading | None:
        """Read one feedback; None when it reports nothing this sender still holds."""
        if self.next == 0:
            return None
        first = _unwrap(feedback.base_seq, self.next - 1)
        reported = 0  # packets of this sender's that the feedback speaks of
        least = None
        for k, arrived_us in enumerate(feedback.arrivals):
            seq = first + k
            item = self.sent.get(seq)
            if item is None:
                continue
            reported += 1
            if arrived_us is None:
                continue
            sent_at, size = item
            arrived = arrived_us / 1e6
            delay = arrived - sent_at  # the one-way delay, but for the two clocks' offset
            least = delay if least is None else min(least, delay)
            last = self._last
            if last is not None and last[0] == seq - 1:
                spread, gap = arrived - last[2], sent_at - last[1]
                if gap < PAIR_SENT_WITHIN and spread < PAIR_LONGEST:
                    self._pairs.append((arrived, size * 8 / spread if spread > 0 else float("inf")))
            self._last = (seq, sent_at, arrived)
            if seq not in self._arrived_seqs:
                self._arrived.append((arrived, size, seq))
                self._arrived_seqs.add(seq)
                self._arrived_bytes += size
                span = self._arrivals_span
                self._arrivals_span = (arrived, arrived) if span is None else (span[0], max(span[1], arrived))
            if self._latest is None or seq > self._latest[0]:
                self._latest = (seq, sent_at, delay)
        if reported == 0:
            return None
        self.feedbacks += 1
        if least is not None:
            self._base.append((now, least))
        while self._base and self._base[0][0] < now - BASE_WINDOW:
            self._base.popleft()
        self._base_delay = min(d for _, d in self._base) if self._base else None
        self._capacity_now = self._capacity()
        return DeliveryReading(self._capacity_now, self.queue(now), self.send_bps(now), self._received_bps())

    def _received_bps(self) -> float | None:
        """What arrived over the receiver's last `RECEIVED_WINDOW`, by its own clock."""
        if self._arrivals_span is None:
            return None
        first, newest = self._arrivals_span
        while self._arrived and self._arrived[0][0] <= newest - RECEIVED_WINDOW:
            _, size, seq = self._arrived.popleft()
            self._arrived_seqs.discard(seq)
            self._arrived_bytes -= size
        if newest - first < RECEIVED_WINDOW:
            return None
        return self._arrived_bytes * 8 / RECEIVED_WINDOW

    def _capacity(self) -> float | None:
        if self._last is None:
            return None
        recent = [bps for at, bps in self._pairs if at >= self._last[2] - PAIRS_WINDOW]
        if len(recent) < PAIRS_NEEDED:
            return None
        rate = statistics.median(recent)
        return None if rate == float("inf") else rate

    def queue(self, now: float) -> float | None:
        """How long a packet sent at `now` would wait in the link's queue (s), from the
        latest feedback and what was sent since; None while the link's rate is unknown."""
        capacity, latest, base = self._capacity_now, self._latest, self._base_delay
        if capacity is None or latest is None or base is None:
            return None
        seq, sent_at, delay = latest
        waited = min(delay - base, MOST_QUEUE)  # the latest packet's time in the queue
        behind = 0
        for s in range(seq + 1, self.next):
            item = self.sent.get(s)
            behind += item[1] if item is not None else 0
        # What was sent after it, less what the link has carried since it came out.
        return max(0.0, behind * 8 / capacity - max(0.0, now - sent_at - waited))
