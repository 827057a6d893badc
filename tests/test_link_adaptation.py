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


def test_nacked_loss_cuts_the_rate_at_once_but_not_more_than_twice_a_second():
    rate = RateController(start=4_000_000, minimum=300_000, maximum=6_000_000)
    rate.on_nacks(0.5, now=10.0)
    assert rate.target == 3_000_000
    rate.on_nacks(0.5, now=10.2)  # too soon: the first cut has not been seen yet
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
