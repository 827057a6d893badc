"""The video's answer to the link: the rate controller, the ladder, the keyframe limit
and the pictures the ladder sends smaller (their frame marker still read)."""

import time

import av
import cv2
import numpy as np
import pytest

from teleop_webrtc import frame_marker, marker_release
from teleop_webrtc.encoders import MIN_KEYFRAME_INTERVAL, LowLatencyH264Encoder
from teleop_webrtc.link_adaptation import QualityLadder, RateController, link_bound, link_quality
from teleop_webrtc.patches import PATCHES
from teleop_webrtc.video_track import scaled_i420


def test_the_target_is_the_lower_of_the_receivers_estimate_and_the_loss_based_rate():
    rate = RateController(start=4_000_000, minimum=300_000, maximum=6_000_000)
    assert rate.target == 4_000_000
    rate.on_estimate(3_000_000)  # the receiver's REMB
    assert rate.target == 3_000_000
    rate.on_report(0.30, 80.0)  # heavy loss: the loss-based rate down by half the loss ...
    assert rate.loss_based == 4_000_000 * 0.85 and rate.target == 3_000_000  # (still above the estimate)
    rate.on_report(0.30, 80.0)
    assert rate.target == int(4_000_000 * 0.85 * 0.85)  # ... and now below it
    held = rate.target
    rate.on_report(0.05, 80.0)  # between 2 and 10 %: hold
    assert rate.target == held
    for _ in range(20):  # clean again: grows, but never past what the receiver takes
        rate.on_report(0.0, 80.0)
    assert rate.target == 3_000_000
    rate.on_estimate(50_000)
    assert rate.target == 300_000  # never under the minimum
    assert rate.report.rtt_ms == 80.0


def test_nacked_loss_cuts_the_rate_at_once_but_not_more_than_once_a_second():
    rate = RateController(start=4_000_000, minimum=300_000, maximum=6_000_000)
    rate.on_nacks(0.5, now=10.0)
    assert rate.target == 3_000_000
    rate.on_nacks(0.5, now=10.6)  # too soon: NACKs for what was queued before the cut
    assert rate.target == 3_000_000
    rate.on_nacks(0.05, now=11.0)  # little loss: nothing
    assert rate.target == 3_000_000
    rate.on_nacks(0.5, now=11.0)
    assert rate.target == 2_250_000
    rate.on_nacks(0.25, now=12.0, sent_bps=1_000_000)  # below what got through, so a queue drains
    assert rate.target == int(0.85 * 750_000)


def test_a_cut_on_nacked_loss_drains_the_queue_and_the_same_overflow_never_compounds():
    """A NACK that comes a queue's length late names a link that overflows: with the
    cut, the encoder pauses for the queue's length less the link's own round trip. A
    few percent lost cut nothing, however late their NACKs (a busy receiver is late
    too). Seen again within the second, the same overflow lowers the rate only to what
    got through, never by compounding."""
    radio = RateController(start=2_000_000, minimum=300_000, maximum=4_000_000)
    radio.on_report(0.0, 40.0)
    radio.on_nacks(0.05, now=10.0, sent_bps=2_000_000, nack_age=0.30)
    assert radio.target == 2_000_000 and radio.drains == 0 and not radio.draining(10.0)
    queued = RateController(start=2_000_000, minimum=300_000, maximum=4_000_000)
    queued.on_report(0.0, 40.0)
    queued.on_nacks(0.2, now=10.0, sent_bps=2_000_000, nack_age=0.30)
    assert queued.target == int(0.85 * 2_000_000 * 0.8) and queued.drains == 1
    assert queued.draining(10.25) and not queued.draining(10.27)  # 300 - 40 ms
    queued.on_nacks(0.6, now=10.1, sent_bps=2_000_000, nack_age=0.30)  # more of it is known now
    assert queued.target == int(0.85 * 2_000_000 * 0.4) and queued.drains == 1
    queued.on_nacks(0.6, now=10.2, sent_bps=2_000_000, nack_age=0.30)
    assert queued.target == int(0.85 * 2_000_000 * 0.4), "the same overflow again: no further cut"
    prompt = RateController(start=2_000_000, minimum=300_000, maximum=4_000_000)
    prompt.on_report(0.0, 40.0)
    prompt.on_nacks(0.2, now=10.0, sent_bps=2_000_000, nack_age=0.03)  # as soon as a round trip
    assert prompt.drains == 0 and not prompt.draining(10.0), "no queue: nothing to drain"


def test_the_ladder_steps_down_at_once_and_up_only_after_holding_above_the_next_rung():
    ladder = QualityLadder(full_fps=30, pixels=2 * 960 * 960)
    assert (ladder.rung.fps, ladder.rung.scale) == (30, 1.0)
    assert ladder.update(1.5e6, now=0.0).fps == 20  # below 2 Mbit/s: fewer frames first
    assert ladder.update(1.0e6, now=0.1).scale == 0.75  # then a smaller picture
    assert ladder.update(0.2e6, now=0.2).scale == 0.5
    assert ladder.update(1.1e6, now=0.3).scale == 0.5  # not 25 % above 0.9 Mbit/s yet
    assert ladder.update(1.2e6, now=0.4).scale == 0.5  # above, but not for 2 s
    assert ladder.update(1.2e6, now=2.5).scale == 0.75
    assert ladder.update(3.0e6, now=2.6).scale == 0.75  # one rung at a time
    assert ladder.update(3.0e6, now=4.7).fps == 20
    assert ladder.update(3.0e6, now=6.8).fps == 30
    small = QualityLadder(full_fps=15, pixels=2 * 480 * 480)  # thresholds scale with the picture
    assert small.update(0.6e6).fps == 15 and small.update(0.3e6).scale == 0.75


def test_a_still_picture_on_a_good_link_keeps_its_rate_and_size():
    """A still scene needs few bits, and the estimate follows what the receiver gets: a
    target that low is the picture's, not the link's, and steps nothing down. The same
    target with the encoder sending all it may, or with loss, is the link's."""
    ladder = QualityLadder(full_fps=30, pixels=2 * 960 * 960)
    for k in range(40):  # ten seconds of a still picture: 0.4 of a 0.6 Mbit/s target used
        assert ladder.update(0.6e6, now=0.25 * k, link_bound=False) == ladder.rungs[0]
    assert ladder.steps == 0
    assert ladder.update(0.6e6, now=10.0, link_bound=True).scale == 0.5  # the link's: at once
    rate = RateController(2_500_000, 500_000, 6_000_000)
    assert not link_bound(0.6e6, 0.4e6, 0.0, rate, now=10.0)  # sends two thirds: the picture's
    assert link_bound(0.6e6, 0.45e6, 0.0, rate, now=10.0)  # three quarters: it binds
    assert link_bound(0.6e6, 0.1e6, 0.05, rate, now=10.0)  # little sent, but lost: the link's
    assert not link_bound(0.6e6, None, 0.0, rate, now=10.0)  # nothing known of what is sent yet
    rate.on_delivery(1.0e6, 0.2, 3.0e6, now=9.0)
    rate.on_delivery(1.0e6, 0.2, 3.0e6, now=9.02)  # a queue builds behind a slower link
    assert rate.capacity_cap is not None and link_bound(0.6e6, 0.1e6, 0.0, rate, now=10.0)


def test_a_small_picture_with_room_climbs_back_and_a_refused_try_waits_longer():
    """Once the ladder has made the picture small and slow it needs few bits, so the
    estimate (what the receiver gets, and half again) never shows the room the link has:
    with the encoder using less than its target and nothing lost, the rung above is tried
    after a hold; a try the link refuses at once makes the next wait twice as long."""
    from teleop_webrtc.link_adaptation import PROBE_HOLD_MAX, UP_HOLD

    ladder = QualityLadder(full_fps=30, pixels=2 * 960 * 960)
    assert ladder.update(0.3e6, now=0.0, link_bound=True).scale == 0.5  # a real squeeze: down at once
    t, seen = 0.0, []
    while t < 3 * UP_HOLD + 1.0:  # the link is back; the small picture uses a third of its target
        t += 0.25
        seen.append(ladder.update(0.6e6, now=t, link_bound=False))
    assert seen[-1] == ladder.rungs[0], "climbed back, one rung a hold"
    assert len({r.fps for r in seen}) == 4
    ladder.update(0.3e6, now=t + 1.0, link_bound=True)  # the full picture is too much: refused at once
    assert ladder.probe_hold == 2 * UP_HOLD
    for k in range(1, 400):  # refused each time: the wait grows, up to its longest
        ladder.update(0.6e6, now=t + 1.0 + 0.25 * k, link_bound=False)
        if ladder.index < len(ladder.rungs) - 1:
            ladder.update(0.3e6, now=t + 1.0 + 0.25 * k + 0.01, link_bound=True)
    assert ladder.probe_hold == PROBE_HOLD_MAX


def test_link_quality_says_poor_on_loss_delay_or_a_starved_encoder():
    assert link_quality(0.0, 40.0, 3e6, 5e5) == "good"
    assert link_quality(0.02, 40.0, 3e6, 5e5) == "fair"
    assert link_quality(0.08, 40.0, 3e6, 5e5) == "poor"
    assert link_quality(0.0, 400.0, 3e6, 5e5) == "poor"
    assert link_quality(0.0, 40.0, 5e5, 5e5) == "poor"
    assert link_quality(0.0, 40.0, 5e5, 5e5, sent_bps=4.8e5) == "poor"  # it sends all it may
    assert link_quality(0.0, 5.0, 5e5, 5e5, sent_bps=0.8e5) == "good"  # a still picture on a LAN


def _frames(n, w=320, h=160):
    rng = np.random.default_rng(1)
    for k in range(n):
        f = av.VideoFrame.from_ndarray(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), format="rgb24")
        f.pts, f.time_base = (
            k * 3000,
            av.Fraction(1, 90000) if hasattr(av, "Fraction") else __import__("fractions").Fraction(1, 90000),
        )
        yield f


def test_keyframes_asked_for_too_often_are_owed_not_sent_each_time():
    enc = LowLatencyH264Encoder(fps=30)
    frames = list(_frames(12))
    list(enc._encode_frame(frames[0], False))  # the first is a keyframe
    list(enc._encode_frame(frames[1], True))  # asked for at once: the first may have been lost
    assert enc.keyframes == 2, "a keyframe of a new codec does not hold back one asked for"
    for f in frames[2:6]:  # a receiver asking for one with every frame (a lossy link)
        list(enc._encode_frame(f, True))
    assert enc.keyframes == 2, "within the interval the requests wait"
    enc._asked_keyframe_at -= MIN_KEYFRAME_INTERVAL  # the interval has passed
    list(enc._encode_frame(frames[6], False))  # the owed one comes due by itself
    assert enc.keyframes == 3
    list(enc._encode_frame(frames[7], False))
    assert enc.keyframes == 3


def _access_unit_sizes(enc, frames, force=False):
    """Bytes each frame came out as (0: nothing sent), and whether it was a keyframe."""
    out, units = [], []
    enc.on_access_unit = lambda _id, _frame, data: units.append(data)
    for f in frames:
        units.clear()
        list(enc._encode_frame(f, force))
        data = b"".join(units)
        out.append((len(data), bool(data) and marker_release._is_h264_keyframe(data)))
    return out


def test_while_the_link_drains_nothing_is_sent_and_a_small_keyframe_starts_it_again():
    """After a cut on an overflowing link the encoder sends no frame for as long as the
    queue needs to drain, then a keyframe at the new rate no bigger than about a frame's
    share of it (a frame's worth of buffer), and from then on ordinary frames."""
    rate = RateController(start=2_000_000, minimum=300_000, maximum=4_000_000)
    enc = LowLatencyH264Encoder(fps=15)
    enc.rate = rate
    frames = list(_frames(30, w=640, h=320))
    before = _access_unit_sizes(enc, frames[:8])
    assert before[0][1] and all(n > 0 and not k for n, k in before[1:]), before
    rate.on_report(0.0, 20.0)  # the link's round trip without a queue
    now = time.monotonic()
    rate.on_nacks(0.5, now=now, sent_bps=2_000_000, nack_age=0.27)  # 250 ms behind a queue
    assert rate.drains == 1 and abs(rate.drain_until - (now + 0.25)) < 1e-6
    assert rate.target == int(0.85 * 2_000_000 * 0.5)
    during = _access_unit_sizes(enc, frames[8:10])
    assert during == [(0, False), (0, False)] and enc.skipped == 2
    rate.drain_until = time.monotonic()  # the queue has drained
    after = _access_unit_sizes(enc, frames[10:20])
    size, key = after[0]
    assert key, "the picture starts again with a keyframe"
    assert enc.codec.bit_rate == rate.target
    per_frame = rate.target / 8 / 15
    assert size < 1.2 * per_frame, (size, per_frame)  # (two frames' buffer: 1.4 frames)
    assert all(n > 0 and not k for n, k in after[1:]), after


def test_a_picture_the_ladder_sent_smaller_still_carries_a_readable_marker():
    h, eye = 480, 480
    layout = frame_marker.MarkerLayout.for_frame(h, eye)
    rgb = np.full((h, 2 * eye, 3), 90, np.uint8)
    i420 = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)
    frame_marker.stamp(i420[:h], 123456, layout)
    for scale in (0.75, 0.5):
        small = scaled_i420(i420, scale)
        sh = small.shape[0] * 2 // 3
        assert small.shape[1] < 2 * eye and sh < h
        back = cv2.resize(small[:sh], (2 * eye, h), interpolation=cv2.INTER_NEAREST)  # as the client reads it
        assert frame_marker.read(back, layout) == 123456, scale
        rgb_small = cv2.cvtColor(small, cv2.COLOR_YUV2RGB_I420)  # a valid I420 picture
        assert rgb_small.shape[:2] == (sh, small.shape[1])


def _video_packets(frames, per_frame=3, keyframes=(0,), lost=(), start_seq=65530, sps=False):
    """RTP packets of `frames` H.264 access units, 15 a second, `per_frame` packets
    each (the last with the marker), their payloads Annex B as aiortc depayloads them
    (with `sps`, a keyframe begins with its sequence parameter set, as libx264's do);
    the packets numbered in `lost` never arrive."""
    from aiortc.rtp import RtpPacket

    out, seq = [], start_seq
    for f in range(frames):
        nal = (0x67 if sps else 0x65) if f in keyframes else 0x41  # SPS or IDR slice, or a non-IDR one
        for k in range(per_frame):
            p = RtpPacket(
                payload_type=96, sequence_number=seq & 0xFFFF, timestamp=(4_294_960_000 + f * 6000) & 0xFFFFFFFF
            )
            p.marker = int(k == per_frame - 1)
            p._data = (b"\x00\x00\x00\x01" + bytes([nal]) if k == 0 else b"") + bytes([f, k]) * 20
            if seq - start_seq not in lost:
                out.append(p)
            seq += 1
    return out


def _feed(buffer, packets):
    """What a receiver gets from its jitter buffer: each frame (its number) and each PLI."""
    shown, plis = [], 0
    for p in packets:
        pli, frame = buffer.add(p)
        plis += bool(pli)
        if frame is not None:
            shown.append(frame.data[5] if frame.data.startswith(b"\x00\x00\x00\x01") else frame.data[0])
    return shown, plis


def test_a_packet_lost_for_good_freezes_the_python_client_only_until_the_next_keyframe():
    """aiortc waits for a lost video packet until 512 more have come (seconds at a low
    rate). The client's jitter buffer gives the hole up 300 ms of stream past it, asks
    for a keyframe, drops the frames that refer to what was lost, and shows the
    keyframe and what follows; sequence numbers and timestamps wrap on the way."""
    import aiortc.rtcrtpreceiver as receiver
    from aiortc.jitterbuffer import JitterBuffer

    PATCHES.release_on_marker()
    buffer = receiver.JitterBuffer(capacity=512, is_video=True)
    # 20 frames; frame 4's middle packet is lost; the sender's next keyframe is frame 9.
    packets = _video_packets(20, keyframes=(0, 9), lost={4 * 3 + 1})
    shown, plis = _feed(buffer, packets)
    assert shown[:4] == [0, 1, 2, 3]
    assert 4 not in shown and not set(shown) & {5, 6, 7, 8}  # they refer to the lost packet
    assert shown[4:] == list(range(9, 20)), shown
    assert plis >= 1 and buffer.given_up == 1
    # Without giving up (aiortc's own buffer), nothing after the hole is ever shown.
    plain, _ = _feed(JitterBuffer(capacity=512, is_video=True), _video_packets(20, keyframes=(0, 9), lost={13}))
    assert max(plain) < 4, plain
    # A hole that a retransmission fills in time loses nothing.
    late = _video_packets(20, keyframes=(0, 9))
    late.insert(4 * 3 + 3, late.pop(4 * 3 + 1))  # frame 4's middle packet comes after its last
    again, _ = _feed(receiver.JitterBuffer(capacity=512, is_video=True), late)
    assert again == list(range(20)), again


def test_the_client_waits_for_a_hole_as_long_as_the_links_resends_take():
    """On a long round trip a resent packet comes later than the 300 ms a hole is
    waited for: the first such hole is given up, but the client learns how late resends
    come and waits half as long again for the next, so a filled hole loses nothing."""
    import aiortc.rtcrtpreceiver as receiver

    PATCHES.release_on_marker()

    def resent_late(packets, frame, frames_late):
        """Frame `frame`'s middle packet arrives after the last of `frames_late` frames on."""
        late = packets.pop(frame * 3 + 1)
        packets.insert((frame + frames_late) * 3 + 2, late)
        return packets

    packets = resent_late(resent_late(_video_packets(40, keyframes=(0, 12)), 3, 7), 20, 7)
    buffer = receiver.JitterBuffer(capacity=512, is_video=True)
    shown, _ = _feed(buffer, packets)
    assert shown[:3] == [0, 1, 2] and not set(shown) & set(range(3, 12)), shown  # the first: too late
    assert shown[3:] == list(range(12, 40)), shown  # the second: waited for (467 ms), all shown
    assert buffer.given_up == 1
    # Without the first lesson the second hole is given up as well.
    fresh = receiver.JitterBuffer(capacity=512, is_video=True)
    alone, _ = _feed(fresh, resent_late(_video_packets(40, keyframes=(0, 12)), 20, 7))
    assert 20 not in alone and fresh.given_up == 1, alone
    # However late a resend once came, a hole is waited for a second at most.
    fresh.add(_video_packets(1)[0])
    assert fresh.hole_wait_ticks() <= marker_release.MOST_HOLE_WAIT_TICKS


def test_a_keyframe_after_a_hole_ends_the_wait_for_it_at_once():
    """The sender answers a loss it will not resend with a keyframe: once that keyframe
    has begun to arrive the client stops waiting for the hole and shows the keyframe
    as soon as it is complete, not only once the stream is 300 ms past the hole."""
    import aiortc.rtcrtpreceiver as receiver

    PATCHES.release_on_marker()
    buffer = receiver.JitterBuffer(capacity=512, is_video=True)
    # Frame 4's middle packet never comes; the keyframe is frame 6, 133 ms after it.
    packets = _video_packets(20, keyframes=(0, 6), lost={4 * 3 + 1}, sps=True)
    released_on = {}
    for n, p in enumerate(packets):
        _, frame = buffer.add(p)
        if frame is not None:
            released_on[frame.data[5]] = n
    assert sorted(released_on) == [0, 1, 2, 3, *range(6, 20)], released_on
    keyframe_last = 6 * 3 + 2 - 1  # the index of its last packet, one packet before it lost
    assert packets[keyframe_last].marker and packets[keyframe_last]._data[:2] == bytes([6, 2])
    assert released_on[6] == keyframe_last, (released_on[6], keyframe_last)


def test_a_link_that_drops_the_tail_of_each_frame_freezes_the_client_only_until_the_keyframe():
    """A full queue drops the end of each burst: every frame loses its last packet, the
    one with the marker, so no frame boundary after the hole is ever seen. The client
    still gives the hole up at the keyframe (it begins with its sequence parameter set)
    and shows it and what follows, instead of dropping it with the broken frames."""
    import aiortc.rtcrtpreceiver as receiver

    PATCHES.release_on_marker()
    buffer = receiver.JitterBuffer(capacity=512, is_video=True)
    tails = {f * 3 + 2 for f in range(4, 9)}  # frames 4 to 8 lose their last packet
    shown, plis = _feed(buffer, _video_packets(20, keyframes=(0, 9), lost=tails, sps=True))
    assert shown[:4] == [0, 1, 2, 3]
    assert shown[4:] == list(range(9, 20)), shown
    assert plis >= 1 and buffer.given_up >= 1


def _sender_with_history(ages):
    """A real aiortc video sender (its transport never started) whose history holds one
    1000-byte packet per age (s), numbered from 0, stamped as aiortc stamps them; what it
    would resend is written down instead of going out."""
    from aiortc import RTCCertificate, RTCDtlsTransport, RTCIceGatherer, RTCIceTransport, clock
    from aiortc.rtcrtpsender import RTCRtpSender
    from aiortc.rtp import RTP_HISTORY_SIZE, RtpPacket

    PATCHES.resend_with_care()
    dtls = RTCDtlsTransport(RTCIceTransport(RTCIceGatherer()), [RTCCertificate.generateCertificate()])
    sender = RTCRtpSender("video", dtls)
    sender.careful_resends = True
    history = sender._RTCRtpSender__rtp_history
    now = clock.current_ntp_time()
    sender.stamped_at = time.monotonic()
    for seq, age in enumerate(ages):
        p = RtpPacket(payload_type=96, sequence_number=seq, timestamp=seq * 3000)
        p.payload = bytes(1000)
        p.extensions.abs_send_time = ((now - int(age * (1 << 32))) >> 14) & 0x00FFFFFF
        history[seq % RTP_HISTORY_SIZE] = p
    sender.went_out = []

    async def retransmit(seq):
        sender.went_out.append(seq)

    sender._retransmit = retransmit
    return sender


@pytest.fixture
def loop():
    """An event loop of the test's own, current while it runs (aiortc's objects want one)."""
    import asyncio

    loop = asyncio.new_event_loop()
    asyncio.set_event_loop(loop)
    yield loop
    asyncio.set_event_loop(None)
    loop.close()


def test_a_lost_packet_is_resent_once_a_round_trip_and_never_once_too_old(loop):
    """aiortc's receiver asks again for everything still missing with each new hole, and
    aiortc's sender resent it all each time: behind a full queue that kept the queue
    full. Asked for twice within a round trip, a packet goes out once; one older than the
    receiver waits for does not go out, and a keyframe is asked of the encoder instead;
    none goes out while a queue drains. The NACK's first-time packets reach the link
    adaptation with the loss and rate they were sent at."""
    from aiortc.rtp import RTCP_RTPFB_NACK, RtcpRtpfbPacket

    ages = [0.5 - 0.008 * k for k in range(64)]  # 64 packets over half a second
    sender = _sender_with_history(ages)
    heard = []
    sender.on_nacks = lambda age, loss, sent_bps: heard.append((age, loss, sent_bps))
    sender._RTCRtpSender__rtt = 0.2

    def nack(*seqs):
        packet = RtcpRtpfbPacket(fmt=RTCP_RTPFB_NACK, ssrc=1, media_ssrc=2, lost=list(seqs))
        loop.run_until_complete(sender._handle_rtcp_packet(packet))

    nack(60, 61)
    assert sender.went_out == [60, 61] and sender.nacked == 2
    ((age, loss, sent_bps),) = heard
    # The age is reckoned when the NACK is handled: the history was stamped a moment before.
    waited = time.monotonic() - sender.stamped_at
    assert ages[61] - 0.001 < age < ages[61] + waited + 0.001, (age, ages[61], waited)
    assert abs(loss - 2 / 62) < 1e-9
    assert abs(sent_bps - 62 * 1012 * 8 / (ages[0] - ages[61])) < 0.01 * sent_bps
    nack(60, 61, 62)  # asked again at once (the next hole): only the new one goes out
    assert sender.went_out == [60, 61, 62] and sender.nacked == 3 and len(heard) == 2
    nack(60)  # again, nothing new: the link adaptation hears nothing
    assert sender.went_out == [60, 61, 62] and len(heard) == 2
    assert not sender._RTCRtpSender__force_keyframe
    nack(3)  # 0.48 s old: too old to resend; a keyframe instead (none was sent since)
    assert sender.went_out == [60, 61, 62] and sender.resends_refused >= 1
    assert sender._RTCRtpSender__force_keyframe
    sender._RTCRtpSender__force_keyframe = False
    nack(3)  # asked for again: it was answered already
    assert not sender._RTCRtpSender__force_keyframe
    sender.resends_paused = lambda: True
    nack(50)
    assert sender.went_out == [60, 61, 62]
    sender.resends_paused = lambda: False
    sender._RTCRtpSender__rtt = 0.0  # a round trip later
    nack(60)
    assert sender.went_out == [60, 61, 62, 60]


def test_while_a_stream_settles_only_loss_or_a_queue_says_the_link_is_poor():
    """The receiver's estimate starts from nothing and the first keyframe fills any target:
    in the first seconds a target the encoder fills is not yet the link's word."""
    from teleop_webrtc.link_adaptation import SETTLING

    rate = RateController(2_500_000, 500_000, 6_000_000)
    assert not link_bound(0.6e6, 0.9e6, 0.0, rate, now=1.0, since_start=1.0)
    assert link_bound(0.6e6, 0.9e6, 0.0, rate, now=1.0 + SETTLING, since_start=SETTLING)
    assert link_bound(0.6e6, 0.9e6, 0.05, rate, now=1.0, since_start=1.0)  # loss speaks at once


def test_a_receivers_lower_estimate_is_followed_only_where_the_link_binds():
    """aiortc's receiver estimates from what it gets, so a still picture's REMB falls to
    what the picture needs: heard as the link only where the encoder sends about its
    target, or the link loses packets."""
    rate = RateController(2_500_000, 500_000, 6_000_000)
    rate.on_sent(0.3e6)  # a still picture: a fraction of its target
    rate.on_estimate(0.5e6)
    assert rate.estimate == 2_500_000
    rate.on_estimate(3.0e6)  # a higher one is always heard
    assert rate.estimate == 3_000_000
    rate.on_sent(2.8e6)  # the picture moves and fills its target: the link's word now
    rate.on_estimate(1.2e6)
    assert rate.estimate == 1_200_000
    rate.on_sent(0.2e6)
    rate.on_report(0.06, 20.0)  # little sent, but lost: the link's word too
    rate.on_estimate(0.7e6)
    assert rate.estimate == 700_000


def test_a_receivers_lower_estimate_is_passed_over_where_it_says_nothing_of_the_link():
    """A receiver's REMB follows what it gets (its first one is what it got), so on a
    link far faster than the stream it says only what the picture needed, or that the
    receiver was busy. It is passed over where the sender reads the link itself from the
    transport-wide feedback and that shows no queue nor loss, and where it is about what
    was sent; with a queue seen, with loss, or with the reading gone stale, a REMB under
    what was sent is taken."""
    from teleop_webrtc.link_adaptation import FEEDBACK_FRESH

    def sending(rate):
        rate.on_sent(2.5e6)  # about what the picture needs: not limited by the picture
        return rate

    fast = sending(RateController(start=3_000_000, minimum=500_000, maximum=6_000_000))
    fast.on_delivery(None, None, 2.5e6, now=10.0)  # back-to-back packets arrive unspread
    fast.on_estimate(2_000_000, now=10.2)
    assert fast.target == 3_000_000
    fast.on_estimate(2_000_000, now=10.0 + FEEDBACK_FRESH + 0.1)  # the reading is stale
    assert fast.target == 2_000_000

    unread = sending(RateController(start=3_000_000, minimum=500_000, maximum=6_000_000))
    unread.on_estimate(2_400_000, now=10.2)  # no feedback of its own, but the receiver got it all
    assert unread.target == 3_000_000
    unread.on_estimate(2_000_000, now=10.4)  # less than was sent: REMB is all there is
    assert unread.target == 2_000_000

    queued = sending(RateController(start=3_000_000, minimum=500_000, maximum=6_000_000))
    queued.on_delivery(None, None, 2.5e6, now=10.0)
    queued.on_delivery(3.0e6, 0.08, 2.5e6, now=10.1)  # a queue, though not (yet) a squeeze
    assert queued.capacity_cap is None
    queued.on_estimate(2_000_000, now=10.2)
    assert queued.target == 2_000_000

    lossy = sending(RateController(start=3_000_000, minimum=500_000, maximum=6_000_000))
    lossy.on_delivery(None, None, 2.5e6, now=10.0)
    lossy.on_report(0.05, 20.0, now=10.1)
    lossy.on_estimate(2_400_000, now=10.2)
    assert lossy.target == 2_400_000


def test_a_new_rate_reopens_the_encoder_only_where_it_changes_what_is_sent():
    """A new rate means a new libx264 and a keyframe, the stream's slowest frame. A
    rise is worth one only where the encoder sends about all it has, a fall only where
    it sends more than the new rate allows (or the rate falls fast), and neither within
    a second of the last opening nor for a small step."""
    from teleop_webrtc.encoders import rate_reopens

    assert rate_reopens(2e6, 2.6e6, sent_bps=1.9e6, since_open=2.0)  # the picture wants more
    assert not rate_reopens(2e6, 2.6e6, sent_bps=1.2e6, since_open=2.0)  # it has more than it needs
    assert not rate_reopens(2e6, 2.4e6, sent_bps=1.9e6, since_open=2.0)  # a small rise
    assert not rate_reopens(2e6, 2.6e6, sent_bps=1.9e6, since_open=0.5)  # too soon
    assert rate_reopens(2e6, 1.6e6, sent_bps=1.5e6, since_open=2.0)  # over the new rate's share
    assert not rate_reopens(2e6, 1.6e6, sent_bps=0.9e6, since_open=2.0)  # already under it
    assert rate_reopens(2e6, 1.3e6, sent_bps=0.2e6, since_open=0.1)  # a fast fall: at once
    assert rate_reopens(2e6, 2.6e6, sent_bps=None, since_open=2.0)  # output not known yet

    class Target:
        """The rate controller, as the encoder sees it."""

        def __init__(self, bps):
            self.target = bps

        def draining(self, now):
            return False

    def encoder(bps, pictures):
        clock = iter(k / 30 for k in range(1000))
        enc = LowLatencyH264Encoder(fps=30, clock=lambda: next(clock))
        enc.rate = Target(bps)
        for f in pictures[:40]:  # 1.3 s of frames at 30 a second
            list(enc._encode_frame(f, False))
        return enc

    grey = list(_frames(44, w=640, h=320))
    for f in grey:
        f.planes[0].update(bytes(f.planes[0].buffer_size))  # (the same flat picture each time)
    still = encoder(2_000_000, grey)  # a picture that needs a small share of its rate
    assert still.sent_bps(40 / 30) < 0.2e6
    still.rate.target = 3_000_000
    list(still._encode_frame(grey[40], False))
    still.rate.target = 1_600_000
    list(still._encode_frame(grey[41], False))
    assert still.reopened == 0 and still.keyframes == 1 and still.codec.bit_rate == 2_000_000
    still.rate.target = 1_000_000  # a fast fall: the encoder's bursts must fit it now
    list(still._encode_frame(grey[42], False))
    assert still.reopened == 1 and still.keyframes == 2 and still.codec.bit_rate == 1_000_000

    noise = list(_frames(44, w=640, h=320))
    busy = encoder(500_000, noise)  # a picture that takes all it is given
    assert busy.sent_bps(40 / 30) >= 0.8 * 500_000, busy.sent_bps(40 / 30)
    busy.rate.target = 700_000
    list(busy._encode_frame(noise[40], False))
    assert busy.reopened == 1 and busy.codec.bit_rate == 700_000


def test_a_faster_stream_is_a_rung_of_its_own_above_the_ladder():
    """--fps 60 sends 60 where the link has the bits for it, and the ladder below it as before."""
    ladder = QualityLadder(full_fps=60, pixels=2 * 960 * 960)
    assert [r.fps for r in ladder.rungs] == [60, 30, 20, 15, 10]
    assert ladder.rung.fps == 60 and ladder.rungs[0].min_bps == 4.0e6  # twice the frames, twice the bits
    assert ladder.update(3.0e6, now=0.0).fps == 30  # 30 fps's bits: 30 fps of the full picture
    assert ladder.update(5.5e6, now=0.1).fps == 30  # 25 % above the rung, but not for 2 s yet
    assert ladder.update(5.5e6, now=2.2).fps == 60
    assert [r.fps for r in QualityLadder(full_fps=30, pixels=2 * 960 * 960).rungs] == [30, 20, 15, 10]
