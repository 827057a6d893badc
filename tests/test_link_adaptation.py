"""The video's answer to the link: the rate controller, the ladder, the keyframe limit
and the pictures the ladder sends smaller (their frame marker still read)."""

import av
import cv2
import numpy as np

from teleop_server import frame_marker
from teleop_server.encoders import MIN_KEYFRAME_INTERVAL, LowLatencyH264Encoder
from teleop_server.link_adaptation import QualityLadder, RateController, link_quality
from teleop_server.video_track import scaled_i420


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


def test_link_quality_says_poor_on_loss_delay_or_a_starved_encoder():
    assert link_quality(0.0, 40.0, 3e6, 5e5) == "good"
    assert link_quality(0.02, 40.0, 3e6, 5e5) == "fair"
    assert link_quality(0.08, 40.0, 3e6, 5e5) == "poor"
    assert link_quality(0.0, 400.0, 3e6, 5e5) == "poor"
    assert link_quality(0.0, 40.0, 5e5, 5e5) == "poor"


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
    for f in frames[1:6]:  # a receiver asking for one with every frame (a lossy link)
        list(enc._encode_frame(f, True))
    assert enc.keyframes == 1, "within the interval the requests wait"
    enc._keyframe_at -= MIN_KEYFRAME_INTERVAL  # the interval has passed
    list(enc._encode_frame(frames[6], False))  # the owed one comes due by itself
    assert enc.keyframes == 2
    list(enc._encode_frame(frames[7], False))
    assert enc.keyframes == 2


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


def _video_packets(frames, per_frame=3, keyframes=(0,), lost=(), start_seq=65530):
    """RTP packets of `frames` H.264 access units, 15 a second, `per_frame` packets
    each (the last with the marker), their payloads Annex B as aiortc depayloads them;
    the packets numbered in `lost` never arrive."""
    from aiortc.rtp import RtpPacket

    out, seq = [], start_seq
    for f in range(frames):
        nal = 0x65 if f in keyframes else 0x41  # IDR slice, or a non-IDR one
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
    rate). The client's jitter buffer gives the hole up 150 ms of stream past it, asks
    for a keyframe, drops the frames that refer to what was lost, and shows the
    keyframe and what follows; sequence numbers and timestamps wrap on the way."""
    import aiortc.rtcrtpreceiver as receiver
    from aiortc.jitterbuffer import JitterBuffer

    from teleop_server import webrtc_compat

    webrtc_compat.release_video_frames_on_marker()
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
