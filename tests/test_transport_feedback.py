"""Transport-wide feedback: its wire format, the receiver's log, the sender's reading of
a link that slows, and the rate's answer to it."""

from struct import pack

import pytest
from aiortc.rtp import RtcpPacket

from teleop_webrtc import transport_feedback as tf
from teleop_webrtc.link_adaptation import (
    CAPACITY_HOLD,
    CAPACITY_SHARE,
    DRAIN_MAX,
    ESTIMATE_GROWTH,
    OVERUSE_BACKOFF,
    QUEUE_KEPT,
    QUEUE_LIMIT,
    RECEIVED_HEADROOM,
    RateController,
)
from teleop_webrtc.patches import PATCHES


def test_feedback_comes_back_as_it_was_sent_lost_late_and_early_packets_included():
    t0 = 5_000_000
    arrivals = [t0 + 1000 * k for k in range(40)]
    arrivals[1] = arrivals[7] = None  # lost
    arrivals[3] = arrivals[2] - 5000  # arrived before the one sent before it
    arrivals[10] = t0 + 300_000  # long after: a two-byte delta
    for k in range(20, 34):
        arrivals[k] = None  # a run of losses: a run-length chunk
    packet = tf.build_feedback(0x1111, 0x2222, 65530, arrivals, 300)  # the sequence wraps
    assert packet[0] & 0x1F == tf.FMT and packet[1] == tf.RTPFB and len(packet) % 4 == 0
    fb = tf.parse_feedback(packet[12:])
    assert (fb.base_seq, fb.count, len(fb.arrivals)) == (65530, 300 & 0xFF, 40)
    for sent, got in zip(arrivals, fb.arrivals, strict=True):
        assert (sent is None) == (got is None)
        if sent is not None:
            assert abs(got - sent) <= tf.DELTA_US, (sent, got)


def test_feedback_in_chromiums_one_bit_chunks_is_read():
    """Chromium also writes fourteen one-bit symbols a chunk (received with a small
    delta, or not), which this stack's writer never does."""
    reference = 1000  # x 64 ms
    symbols = [1, 1, 0, 1] + [0] * 10  # 14 one-bit symbols
    chunk = 0x8000
    for j, s in enumerate(symbols):
        chunk |= s << (13 - j)
    deltas = bytes([4, 8, 12])  # 1, 2 and 3 ms
    fci = pack("!HHL", 7, 4, (reference << 8) | 9) + pack("!H", chunk) + deltas
    fb = tf.parse_feedback(fci + b"\x00" * (-len(fci) % 4))
    t = reference * tf.REFERENCE_US
    assert fb.arrivals == (t + 1000, t + 3000, None, t + 6000)


@pytest.mark.parametrize(
    "fci, why",
    [
        (b"\x00\x01", "shorter than its header"),
        (pack("!HHL", 0, 3, 0) + pack("!H", 0x2003), "inside its receive deltas"),  # 3 received, no deltas
        (pack("!HHL", 0, 20, 0) + pack("!H", 0x2007), "inside its status chunks"),  # 7 of 20
        (pack("!HHL", 0, 1, 0) + pack("!H", 0x6001) + b"\x00\x00", "reserved"),
    ],
)
def test_malformed_feedback_is_refused_with_a_reason(fci, why):
    with pytest.raises(ValueError, match=why):
        tf.parse_feedback(fci)


def test_feedback_is_read_as_feedback_not_as_a_nack():
    """aiortc reads every RTPFB packet as a NACK: transport feedback would ask for
    resends of packets nobody lost, or, not a multiple of four bytes, drop the whole
    compound packet with the receiver report in it."""
    packet = tf.build_feedback(1, 2, 100, [10_000 + 500 * k for k in range(9)], 0)
    PATCHES.transport_feedback(True)
    (parsed,) = RtcpPacket.parse(packet)
    assert parsed.fmt == tf.FMT and parsed.lost == [] and tf.parse_feedback(parsed.fci).base_seq == 100
    assert bytes(parsed) == packet


def test_the_receivers_log_reports_each_packet_once_in_order_and_gives_late_ones_up():
    log = tf.ArrivalLog(interval_us=20_000)
    for seq, at in [(65534, 1000), (65535, 2000), (1, 4000)]:  # 0 is missing; the numbers wrap
        log.add(seq, at)
    assert log.due(4000)
    fb = tf.parse_feedback(log.take(5, 6, 4000)[12:])
    assert fb.base_seq == 65534 and [a is not None for a in fb.arrivals] == [True, True, False, True]
    log.add(0, 5000)  # too late: already reported lost
    log.add(2, 6000)
    assert not log.due(10_000)  # the interval since the last
    fb = tf.parse_feedback(log.take(5, 6, 30_000)[12:])
    assert fb.base_seq == 2 and len(fb.arrivals) == 1


class SimulatedLink:
    """Frames of packets sent back to back into a rate cap with a queue, their arrivals
    told to a DeliveryWatch through real feedback every 20 ms."""

    def __init__(self, rate_bps: float, delay: float = 0.01):
        self.rate, self.delay = rate_bps, delay
        self.watch, self.log = tf.DeliveryWatch(), tf.ArrivalLog()
        self.free_at = 0.0
        self.pending: list[tuple[float, int]] = []  # (arrival, seq)
        self.queue_at_send: list[tuple[float, float]] = []  # (sent, true queue)
        self.readings: list[tuple[float, tf.DeliveryReading]] = []

    def send_frame(self, now: float, nbytes: int, packet: int = 1200) -> None:
        for n, k in enumerate(range(0, nbytes, packet)):
            size = min(packet, nbytes - k)
            at = now + n * 20e-6  # microseconds apart, as a frame leaves
            seq = self.watch.on_sent(size, at)
            start = max(at, self.free_at)
            self.queue_at_send.append((at, start - at))
            self.free_at = start + (size + tf.WIRE_OVERHEAD) * 8 / self.rate
            self.pending.append((self.free_at + self.delay, seq))

    def run_until(self, until: float, step: float = 0.001) -> None:
        t = self.pending[0][0] if self.pending else until
        while t < until:
            t += step
            for arrival, seq in [p for p in self.pending if p[0] <= t]:
                self.log.add(seq, int(arrival * 1e6))
                self.pending.remove((arrival, seq))
            if self.log.due(int(t * 1e6)):
                fb = tf.parse_feedback(self.log.take(1, 2, int(t * 1e6))[12:])
                reading = self.watch.on_feedback(fb, t + 0.001)
                if reading is not None:
                    self.readings.append((t, reading))


def test_the_sender_reads_what_the_link_carries_and_its_queue_from_the_feedback():
    link = SimulatedLink(8e6)
    now = 0.0
    for _ in range(30):  # 2 s of 15 frames a second, 4 Mbit/s, under an 8 Mbit/s cap
        link.send_frame(now, 33_000)
        link.run_until(now + 1 / 15)
        now += 1 / 15
    capacity = [r.capacity_bps for _, r in link.readings[-10:] if r.capacity_bps]
    assert capacity and all(abs(c - 8e6) < 0.1 * 8e6 for c in capacity), capacity
    assert max(r.queue_s for _, r in link.readings[-10:] if r.queue_s is not None) < 0.05
    # What the receiver got: the 15 frames a second of 33 kB sent (3.96 Mbit/s) and their tags.
    received = [r.received_bps for _, r in link.readings[-10:]]
    assert all(r is not None and abs(r - 4.0e6) < 0.15 * 4.0e6 for r in received), received
    assert link.readings[0][1].received_bps is None  # too soon to say
    link.rate = 1.6e6  # the drop
    drop = now
    for _ in range(3):
        link.send_frame(now, 33_000)
        link.run_until(now + 1 / 15)
        now += 1 / 15
    after = [(t, r) for t, r in link.readings if t > drop and r.capacity_bps and r.capacity_bps < 2e6]
    assert after, "the drop was not seen"
    seen_at, first = after[0]
    assert seen_at - drop < 0.1, seen_at - drop  # within the first frame after the drop
    assert abs(first.capacity_bps - 1.6e6) < 0.15 * 1.6e6, first
    true_queue = link.free_at - now  # what a packet sent now would wait
    last = link.readings[-1][1]
    assert last.queue_s is not None and abs(last.queue_s - true_queue) < 0.06, (last.queue_s, true_queue)


def test_a_link_faster_than_the_sender_tells_no_capacity():
    """On a LAN the packets arrive as they were sent: no pair says what the link
    carries, and nothing is cut."""
    link = SimulatedLink(10e9)
    now = 0.0
    for _ in range(20):
        link.send_frame(now, 33_000)
        link.run_until(now + 1 / 15)
        now += 1 / 15
    assert link.readings and all(r.capacity_bps is None for _, r in link.readings)


def test_a_squeezed_link_cuts_the_rate_under_what_it_carries_and_drains_its_queue():
    rate = RateController(4_000_000, 300_000, 4_000_000)
    rate.on_delivery(1.6e6, 0.08, 4e6, now=10.0)  # one reading: a busy receiver's late burst?
    assert rate.capacity_cap is None and not rate.draining(10.0)
    rate.on_delivery(1.6e6, 0.09, 4e6, now=10.02)  # two in a row: the link slowed
    assert rate.target == int(CAPACITY_SHARE * 1.6e6)
    assert rate.draining(10.02 + 0.09 - QUEUE_KEPT - 0.01) and not rate.draining(10.02 + 0.09 - QUEUE_KEPT + 0.01)
    assert rate.drains == 1 and rate.capacity_cuts == 1
    rate.on_delivery(1.6e6, 0.2, 4e6, now=10.04)  # the same queue seen again: no second drain
    assert rate.drains == 1
    rate.on_delivery(2.0e6, 0.01, 1.4e6, now=11.0)  # it follows what the link carries
    assert rate.target == int(CAPACITY_SHARE * 2.0e6)
    rate.on_delivery(None, 0.0, 1.4e6, now=10.04 + CAPACITY_HOLD + 0.1)  # no queue for long: let go
    assert rate.capacity_cap is None


def test_a_queue_already_long_is_answered_on_the_first_reading():
    rate = RateController(4_000_000, 300_000, 4_000_000)
    rate.on_delivery(1.6e6, 0.2, 4e6, now=1.0)
    assert rate.capacity_cap == CAPACITY_SHARE * 1.6e6 and rate.drain_until == pytest.approx(1.0 + 0.2 - QUEUE_KEPT)


def test_a_long_queue_drains_no_longer_than_the_drain_limit():
    rate = RateController(4_000_000, 300_000, 4_000_000)
    rate.on_delivery(1.6e6, 2.0, 4e6, now=1.0)
    assert rate.drain_until == pytest.approx(1.0 + DRAIN_MAX)


def test_while_squeezed_no_frame_goes_into_a_queue_over_the_limit():
    """Frames already on their way when the drop was seen lengthen the queue after the
    first pause: the encoder asks the feedback's queue of the moment, not the one it
    paused for."""
    queue = {"now": 0.3}
    rate = RateController(4_000_000, 300_000, 4_000_000)
    rate.queue_probe = lambda now: queue["now"]
    assert not rate.draining(1.0)  # not squeezed: the queue alone pauses nothing
    rate.on_delivery(1.6e6, 0.08, 4e6, now=1.0)
    rate.on_delivery(1.6e6, 0.08, 4e6, now=1.02)
    assert rate.draining(1.2)  # the pause for 0.05 s is over, but the queue is 0.3 s
    queue["now"] = QUEUE_LIMIT - 0.01
    assert not rate.draining(1.2)
    queue["now"] = 5.0  # a queue that seems not to drain holds the picture no longer than a drain
    held = [rate.draining(1.3 + 0.05 * k) for k in range(30)]  # a frame every 50 ms
    runs = "".join("x" if h else "." for h in held).split(".")
    assert max(len(r) for r in runs) == round(DRAIN_MAX / 0.05) + 1 and held.count(False) >= 2, runs
    # A NACK's loss from that queue pauses for the queue of now, not the NACK's.
    queue["now"] = 0.1
    rate.on_nacks(0.5, now=1.5, sent_bps=4e6, nack_age=0.35)
    assert rate.drain_until == pytest.approx(1.5 + 0.1 - QUEUE_KEPT)


def test_a_queue_while_sending_less_than_the_link_carries_is_not_a_squeeze():
    """Jitter queues packets too; only sending more than the link carries is a squeeze."""
    rate = RateController(4_000_000, 300_000, 4_000_000)
    for k in range(5):
        rate.on_delivery(6e6, 0.2, 3e6, now=1.0 + 0.02 * k)
    assert rate.capacity_cap is None and rate.drains == 0


def test_without_remb_the_estimate_follows_what_the_receiver_gets_as_remb_would():
    """Chromium sends no REMB once the feedback is negotiated; the sender keeps the
    estimate from the feedback instead: growing slowly while the receiver takes all it is
    sent, never far past it, falling under it when a queue builds, and heard from REMB
    where a receiver sends one. A picture that needs few bits (a still scene) says nothing
    of the link: the estimate stays where it was, so the picture keeps the rate it may
    use the moment it moves, instead of sitting at the minimum, blocky."""
    rate = RateController(2_500_000, 500_000, 6_000_000)
    for k in range(20):  # a still picture: the encoder sends 400 kbit/s of its 2.5 Mbit/s
        rate.on_delivery(None, 0.0, 0.4e6, now=1.0 + 0.05 * k, received_bps=0.4e6)
        rate.on_report(0.0, 5.0, now=1.0 + 0.05 * k)  # no loss: the loss-based rate grows
    assert rate.target == 2_500_000
    start, now = rate.target, 2.0
    for _ in range(100):  # the picture moves: the receiver takes all it is sent
        now += 0.05
        rate.on_delivery(None, 0.0, rate.target, now=now, received_bps=rate.target)
        rate.on_report(0.0, 5.0, now=now)
    grown = rate.target
    assert start * ESTIMATE_GROWTH**4 < grown <= start * ESTIMATE_GROWTH**5.1, (start, grown)
    rate.on_delivery(None, 0.09, grown, now=now + 0.05, received_bps=0.8e6)  # a queue builds
    assert rate.target == int(OVERUSE_BACKOFF * 0.8e6)
    rate.on_delivery(None, 0.09, grown, now=now + 0.1, received_bps=0.7e6)  # the same queue: once
    assert rate.target == int(OVERUSE_BACKOFF * 0.8e6)
    rate.on_estimate(3_000_000)  # a receiver that does send REMB is heard, and only it
    rate.on_delivery(None, 0.0, 3e6, now=now + 1.0, received_bps=0.5e6)
    assert rate.estimate == 3_000_000


def test_without_remb_a_drain_does_not_pass_for_a_receiver_that_wants_less():
    """While the encoder is held the receiver gets nothing: that is the pause, not the
    link, and the estimate does not fall to it."""
    rate = RateController(2_500_000, 500_000, 6_000_000)
    rate.on_delivery(None, 0.0, 2.5e6, now=1.0, received_bps=2.5e6)
    rate.drain_until = 1.4
    rate.on_delivery(None, 0.0, 0.5e6, now=1.5, received_bps=0.6e6)
    assert rate.estimate == 2_500_000
    rate.on_delivery(None, 0.0, 0.5e6, now=2.0, received_bps=0.6e6)  # long after, a picture that needs less
    assert rate.estimate == 2_500_000
    rate.on_delivery(None, 0.0, 2.0e6, now=2.5, received_bps=1.6e6)  # the picture wants it all: REMB's rule
    assert rate.estimate == int(RECEIVED_HEADROOM * 1.6e6 + 10_000)


def test_what_the_receiver_got_counts_a_packet_reported_twice_once():
    """A packet that arrives after its feedback went is reported again in the next one."""
    watch = tf.DeliveryWatch()
    for k in range(60):  # 60 packets of 1000 bytes over 0.6 s
        watch.on_sent(1000, 1.0 + 0.01 * k)
    arrivals = tuple(1_000_000 + 10_000 * k + 5_000 for k in range(60))
    first = watch.on_feedback(tf.Feedback(0, 0, arrivals), now=1.7)
    again = watch.on_feedback(tf.Feedback(30, 1, arrivals[30:]), now=1.72)
    expected = 50 * (1000 + tf.WIRE_OVERHEAD) * 8 / tf.RECEIVED_WINDOW  # the last half second's 50
    assert first.received_bps == pytest.approx(expected, rel=0.03)
    assert again.received_bps == pytest.approx(first.received_bps)
