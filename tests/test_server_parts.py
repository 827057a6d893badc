"""The server's parts on their own: frame marker, wire format, DTLS fix, certificate,
client arbitration, clock mapping, the link watchdog."""

import json
import math
import ssl

import av
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core.clock import ManualClock
from teleop_server import messages
from teleop_server.certs import ensure_certificate
from teleop_server.config import ControlSettings
from teleop_server.control_loop import ClockMapper, ControlLoop
from teleop_server.operators import Client, ControlArbiter
from teleop_webrtc import frame_marker
from teleop_webrtc.patches import PATCHES, BitrateLimits

# -- frame marker ---------------------------------------------------------------------


def _encode_decode(frames_i420, codec: str, bitrate: int):
    """Through a real encoder and decoder, as over WebRTC."""
    h, w = frames_i420[0].shape[0] * 2 // 3, frames_i420[0].shape[1]
    enc = av.CodecContext.create({"h264": "libx264", "vp8": "libvpx"}[codec], "w")
    enc.width, enc.height, enc.pix_fmt, enc.bit_rate = w, h, "yuv420p", bitrate
    enc.time_base = av.Fraction(1, 30) if hasattr(av, "Fraction") else __import__("fractions").Fraction(1, 30)
    if codec == "h264":
        enc.options = {"preset": "ultrafast", "tune": "zerolatency"}
    dec = av.CodecContext.create({"h264": "h264", "vp8": "vp8"}[codec], "r")
    out = []
    for i, img in enumerate(frames_i420):
        f = av.VideoFrame.from_ndarray(img, format="yuv420p")
        f.pts = i
        for pkt in enc.encode(f):
            out += [d.to_ndarray(format="yuv420p")[:h] for d in dec.decode(pkt)]
    for pkt in enc.encode(None):
        out += [d.to_ndarray(format="yuv420p")[:h] for d in dec.decode(pkt)]
    return out


@pytest.mark.parametrize("codec", ["h264", "vp8"])
def test_marker_survives_a_starved_encoder(codec):
    rng = np.random.default_rng(1)
    h, w = 480, 960
    layout = frame_marker.MarkerLayout.for_frame(h, 480)
    numbers = [0, 1, 2, 77, 1000, 65535, 65536, 2**20 - 1, 2**20, 123456]
    import cv2

    # Detailed content panning 3 px a frame (a turning robot) at a starved bitrate.
    texture = cv2.GaussianBlur(rng.integers(0, 255, (h * 3 // 2, w + 64), dtype=np.uint8), (5, 5), 0)
    outside = np.hypot(*np.meshgrid(np.arange(w) % 480 - 240, np.arange(h) - 240)) > 240
    frames = []
    for i, n in enumerate(numbers):
        yuv = np.ascontiguousarray(texture[:, 3 * i : 3 * i + w])
        yuv[:h][outside] = 16
        frame_marker.stamp(yuv[:h], n, layout)
        frames.append(yuv)
    decoded = _encode_decode(frames, codec, bitrate=300_000)
    assert len(decoded) == len(numbers)
    read = [frame_marker.read(y, layout) for y in decoded]
    assert read == [n % 2**20 for n in numbers]


def test_marker_sits_outside_the_lens_circle_and_rejects_noise():
    for eye in (240, 480, 720, 960):
        layout = frame_marker.MarkerLayout.for_frame(eye, eye)
        c = layout.cell
        corners = [(layout.x + layout.cols * c, layout.y), (layout.x + layout.cols * c, layout.y + layout.rows * c)]
        for x, y in corners:
            assert math.hypot(x - eye / 2, y - eye / 2) > eye / 2
    layout = frame_marker.MarkerLayout.for_frame(480, 480)
    rng = np.random.default_rng(0)
    accepted = sum(
        frame_marker.read(rng.integers(0, 255, (480, 960), dtype=np.uint8), layout) is not None for _ in range(400)
    )
    assert accepted < 60  # a 4-bit checksum lets about 1 in 16 random grids through
    assert frame_marker.read(np.zeros((480, 960), np.uint8), layout) is None  # black: no marker


def test_a_report_whose_picture_ran_ahead_is_given_to_the_frame_its_rtp_timestamp_names():
    from teleop_webrtc.video_track import RtpFrameIndex

    index, origin = RtpFrameIndex(), 4_294_000_000  # near the wrap, as a random origin may be
    for n in range(100, 130):
        index.sent(n, (n - 100) * 3000)
    rtp = lambda n: (origin + (n - 100) * 3000) % 2**32  # noqa: E731
    assert [index.frame_of(n, rtp(n)) for n in range(100, 105)] == list(range(100, 105))
    # The picture already shows the next frame; the timing is that of the one named.
    assert index.frame_of(111, rtp(110)) == 110 and index.frame_of(121, rtp(119)) == 119
    assert index.corrected == 2
    assert index.frame_of(125, None) == 125  # no RTP timestamp: the picture's number stands
    fresh = RtpFrameIndex()
    fresh.sent(1, 0)
    assert fresh.frame_of(2, 77) == 2  # too few agreeing reports to know the origin yet


def _paced(camera_fps: float, fps: float, seconds: float = 10.0, jitter: float = 0.004) -> list[bool]:
    from teleop_webrtc.video_track import FramePacer

    rng = np.random.default_rng(7)
    pacer = FramePacer(fps)
    n = int(seconds * camera_fps)
    arrivals = np.arange(n) / camera_fps + rng.uniform(-jitter, jitter, n)
    return [pacer.admit(float(t)) for t in arrivals]


def test_the_pacer_sends_a_camera_at_the_streams_rate_whole_and_a_faster_one_evenly():
    """Each frame goes or is dropped when it comes (none waits for its turn): a camera at
    the stream's rate goes whole through its jitter; at a rung of 20 of 30, two of three
    go, never two dropped in a row; a 60 fps camera at 30 goes every other frame."""
    whole = _paced(30, 30)
    assert all(whole), whole.count(False)
    twenty = _paced(30, 20)
    assert abs(sum(twenty) - 200) <= 2, sum(twenty)
    assert "FF" not in "".join("T" if k else "F" for k in twenty)
    assert abs(sum(_paced(60, 30)) - 300) <= 2
    assert abs(sum(_paced(30, 10)) - 100) <= 2


def test_the_pacer_never_goes_over_the_rate_and_sends_no_burst_after_a_pause():
    from teleop_webrtc.video_track import FramePacer

    sent = np.flatnonzero(_paced(120, 30, jitter=0.0)) / 120.0
    windows = [np.sum((sent >= t) & (sent < t + 1.0)) for t in np.arange(0, 9, 0.25)]
    assert max(windows) <= 31, max(windows)
    pacer = FramePacer(30)
    assert pacer.admit(0.0)
    assert pacer.admit(5.0)  # a camera back after a pause: its first frame goes
    assert not pacer.admit(5.001)  # and the one right behind it does not


def test_unwrap_recovers_the_full_number():
    span = 2**20
    for n in (5, span - 3, span + 7, 10 * span + 12345):
        assert frame_marker.unwrap(n % span, near=n + 40) == n
        assert frame_marker.unwrap(n % span, near=max(0, n - 40)) == n


# -- wire format ----------------------------------------------------------------------


def _pose(**over):
    msg = {
        "type": "pose",
        "seq": 1,
        "t": 1.7e12,
        "source": "xr",
        "hands": {
            "right": {
                "p": [0.1, 1.2, -0.4],
                "q": [0, 0, 0, 1],
                "grip": 1,
                "trigger": 0.5,
                "buttons": [False, True],
                "axes": [0, 0, 0.2, -0.7],
            }
        },
        "head": {"p": [0, 1.6, 0], "q": [0, 0, 0, 1]},
    }
    msg.update(over)
    return json.dumps(msg)


def test_a_valid_pose_parses():
    m = messages.parse_pose(_pose())
    r = m.hands["right"]
    assert r.grip == 1.0 and r.trigger == 0.5 and r.thumbstick == (0.2, -0.7)
    assert m.head.position == (0.0, 1.6, 0.0)


@pytest.mark.parametrize(
    "raw,reason",
    [
        ("nope", "not JSON"),
        ("[1]", "not an object"),
        (_pose(type="other"), "not a pose message"),
        (_pose(seq=-1), "seq"),
        (_pose(t="soon"), "t is not a number"),
        (_pose(hands={"right": {"p": [0, 0], "q": [0, 0, 0, 1]}}), "right.p must be 3 numbers"),
        (_pose(hands={"right": {"p": [0, 0, 0], "q": [0, 0, 0, 0]}}), "unit quaternion"),
        (_pose(hands={"right": {"p": [0, 0, 1e6], "q": [0, 0, 0, 1]}}), "out of range"),
        (_pose(hands={"right": {"p": [0, 0, 0], "q": [0, 0, 0, 1], "grip": 2}}), "grip out of range"),
        (_pose(hands={"tail": {}}), "hands must map"),
        ('{"type": "pose", "seq": 1, "t": 1, "hands": {"right": {"p": [NaN, 0, 0], "q": [0,0,0,1]}}}', "not finite"),
        ("x" * 5000, "too large"),
    ],
)
def test_bad_poses_are_rejected_with_a_reason(raw, reason):
    with pytest.raises(messages.MessageError, match=reason):
        messages.parse_pose(raw)


json_values = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=5)
        | st.dictionaries(
            st.sampled_from(
                [
                    "type",
                    "seq",
                    "t",
                    "hands",
                    "head",
                    "right",
                    "left",
                    "p",
                    "q",
                    "grip",
                    "items",
                    "answer",
                    "request",
                    "level",
                    "job",
                    "axes",
                    "buttons",
                ]
            ),
            inner,
            max_size=6,
        )
    ),
    max_leaves=30,
)


@settings(max_examples=400, deadline=None)
@given(json_values)
def test_any_json_either_parses_or_is_rejected_cleanly(value):
    raw = json.dumps(value)
    for parse in (messages.parse_pose, messages.parse_control):
        try:
            parse(raw)
        except messages.MessageError:
            pass


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_any_bytes_either_parse_or_are_rejected_cleanly(raw):
    for parse in (messages.parse_pose, messages.parse_control):
        try:
            parse(raw)
        except messages.MessageError:
            pass


def test_rate_limit_allows_the_rate_and_drops_the_excess():
    lim = messages.RateLimit(rate=100, burst=10, now=0.0)
    t = 0.0
    allowed = 0
    for i in range(1000):  # 1000 messages in 1 s
        allowed += lim.allow(now=t + i / 1000)
    assert 100 <= allowed <= 115


def test_json_safe_makes_strict_json():
    out = messages.dumps({"a": float("nan"), "b": np.array([1.0, np.inf]), "c": (1, 2)})
    assert json.loads(out) == {"a": None, "b": [1.0, None], "c": [1, 2]}


# -- DTLS -----------------------------------------------------------------------------


def _client_hello_size() -> int:
    from aiortc.rtcdtlstransport import SRTP_AES128_CM_SHA1_80, RTCCertificate
    from OpenSSL import SSL

    cert = RTCCertificate.generateCertificate()
    ctx = cert._create_ssl_context(srtp_profiles=[SRTP_AES128_CM_SHA1_80])
    conn = SSL.Connection(ctx, None)
    conn.set_connect_state()
    with pytest.raises(SSL.WantReadError):
        conn.do_handshake()
    return len(conn.bio_read(65536))


def test_dtls_hello_fits_one_datagram():
    """The fix for Chromium dropping aiortc's fragmented DTLS 1.3 hello stays in place."""
    PATCHES.cap_dtls()
    assert _client_hello_size() < 1200


def test_loopback_candidates_are_offered_when_asked():
    import aioice.ice

    PATCHES.offer_loopback()
    assert "127.0.0.1" in aioice.ice.get_host_addresses(use_ipv4=True, use_ipv6=False)


def test_video_packets_ask_for_zero_playout_delay_once_negotiated():
    from aiortc import rtp
    from aiortc.rtcrtpparameters import RTCRtpHeaderExtensionParameters, RTCRtpParameters

    from teleop_webrtc.aiortc_defaults import PLAYOUT_DELAY_URI

    PATCHES.zero_playout_delay(True)

    def packet_extensions(negotiated):
        m = rtp.HeaderExtensionsMap()
        m.configure(
            RTCRtpParameters(headerExtensions=[RTCRtpHeaderExtensionParameters(id=i, uri=u) for i, u in negotiated])
        )
        pkt = rtp.RtpPacket(payload_type=102, sequence_number=7, timestamp=90000)
        pkt.extensions.mid = "0"
        pkt.payload = b"\x65" * 40
        raw = pkt.serialize(m)
        parsed = rtp.RtpPacket.parse(raw, m)
        assert parsed.payload == pkt.payload and parsed.extensions.mid == "0"
        profile, words = int.from_bytes(raw[12:14], "big"), int.from_bytes(raw[14:16], "big")
        return dict(rtp.unpack_header_extensions(profile, raw[16 : 16 + 4 * words]))

    mid = (1, "urn:ietf:params:rtp-hdrext:sdes:mid")
    assert packet_extensions([mid, (6, PLAYOUT_DELAY_URI)])[6] == b"\x00\x00\x00"
    assert 6 not in packet_extensions([mid])  # a peer that did not accept it gets nothing new


def test_bitrate_limits_are_checked_and_applied():
    from aiortc.codecs import h264

    PATCHES.set_bitrate("h264", BitrateLimits(2_000_000, 400_000, 5_000_000))
    assert (h264.MIN_BITRATE, h264.DEFAULT_BITRATE, h264.MAX_BITRATE) == (400_000, 2_000_000, 5_000_000)
    with pytest.raises(ValueError):
        PATCHES.set_bitrate("h264", BitrateLimits(1, 2, 3))


# -- certificate ----------------------------------------------------------------------


def test_certificate_covers_the_addresses_and_is_reused(tmp_path):
    from cryptography import x509

    cert, key, fp = ensure_certificate(tmp_path, ["127.0.0.1", "192.0.2.7"])
    c = x509.load_pem_x509_certificate(cert.read_bytes())
    san = c.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "192.0.2.7"}
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    assert oct(key.stat().st_mode & 0o777) == "0o600"
    assert ensure_certificate(tmp_path, ["127.0.0.1", "192.0.2.7"])[2] == fp  # same names: reused
    assert ensure_certificate(tmp_path, ["127.0.0.1", "192.0.2.8"])[2] != fp  # new address: new cert
    ctx = ssl.create_default_context(cafile=str(cert))
    assert ctx.cert_store_stats()["x509"] >= 1


# -- client arbitration ---------------------------------------------------------------


def test_one_operator_at_a_time_and_take_over_tells_the_previous():
    told = {"a": [], "b": [], "c": []}
    arb = ControlArbiter()
    clients = {k: Client(k, k.upper(), told[k].append) for k in told}
    assert arb.join(clients["a"], want_control=True)
    assert not arb.join(clients["b"], want_control=True)  # a holds: b watches
    assert not arb.join(clients["c"], want_control=False)
    assert arb.holder == "a"
    arb.take("b")
    assert arb.holder == "b"
    assert told["a"][0] == {"type": "control_lost", "by": "B"}
    assert all(e["type"] != "control_lost" for e in told["c"])
    arb.release("a")  # not the holder: no effect
    assert arb.holder == "b"
    arb.leave("b")
    assert arb.holder is None
    with pytest.raises(KeyError):
        arb.take("ghost")


def test_clock_mapper_follows_a_delay_that_grows_for_good():
    m = ClockMapper(window=2.0)
    for k in range(100):  # 1 s at 10 ms delay
        m.map(k * 0.01, k * 0.01 + 0.010)
    late = [m.map(1.0 + k * 0.01, 1.0 + k * 0.01 + 0.400)[1] for k in range(400)]  # then 400 ms, for 4 s
    assert late[0] == pytest.approx(0.39)  # the first slow ones are late ...
    assert late[-1] == pytest.approx(0.0, abs=1e-9)  # ... and after the window it is the new normal


def test_clock_mapper_keeps_spacing_and_measures_lateness():
    m = ClockMapper()
    sent = [100.0, 100.01, 100.02, 100.03]
    arrival = [5.004, 5.016, 5.0241, 5.2]  # the last one was held up ~170 ms
    mapped = [m.map(s, a) for s, a in zip(sent, arrival)]
    assert mapped[1][0] - mapped[0][0] == pytest.approx(0.01)
    assert mapped[3][1] == pytest.approx(0.2 - 0.03 - 0.0041 + 0.0, abs=0.01)


def test_a_server_too_busy_to_read_holds_the_robot_but_does_not_blame_the_operator():
    from sim.robot import SimRobot

    clock = ManualClock()
    loop = ControlLoop(SimRobot(), settings=ControlSettings(heartbeat_timeout=0.1), clock=clock)
    loop.set_holder("a")

    def listen_for(seconds, heartbeats=True):
        for _ in range(round(seconds / 0.02)):
            loop.listening()
            if heartbeats:
                loop.heartbeat("a")
            loop.tick(clock.monotonic())
            clock.advance(0.02)

    listen_for(0.1)
    assert loop.live and not loop.deaf and [e["type"] for e in loop.events] == ["operator_back"]
    loop.events.clear()
    clock.advance(0.25)  # the network thread stalls: nothing read, heartbeats wait in the socket
    loop.tick(clock.monotonic())
    assert loop.deaf and loop.stalls == 1 and loop.base_source == "none"
    assert loop.live and list(loop.events) == []  # held, but the operator's link is not called lost
    assert loop.pauses == 1, "a pause (counted once however long), not a hold"
    listen_for(0.1)  # it reads again and finds the waiting heartbeats
    assert loop.live and not loop.deaf and list(loop.events) == []
    listen_for(0.25, heartbeats=False)  # now the page itself goes quiet while the server listens
    assert not loop.live and [e["type"] for e in loop.events] == ["operator_lost"]
    assert 0.1 < loop.events[0]["silent_for"] <= 0.1 + 0.02 + 1e-9  # the timeout and a tick
    assert loop.pauses == 1, "a lost operator is held, not paused"
    listen_for(0.04)
    assert loop.live and [e["type"] for e in loop.events] == ["operator_lost", "operator_back"]


def test_samples_dropped_as_late_are_given_as_the_reason_the_arm_does_not_move():
    """A holder whose samples all come later than the lateness bound: the arm cannot
    engage, and the HUD's reason says why instead of showing nothing."""
    from sim.robot import SimRobot
    from teleop_server.control_loop import LATE_SAMPLES

    clock = ManualClock()
    settings = ControlSettings(heartbeat_timeout=5.0, arm_sample_timeout=0.1)
    loop = ControlLoop(SimRobot(), settings=settings, clock=clock)
    loop.set_holder("a")

    def offer(seq: int, delay_ms: float) -> str | None:
        # a sample that took `delay_ms` to arrive
        return loop.submit("a", messages.parse_pose(_pose(seq=seq, t=clock.time() * 1e3 - delay_ms)))

    loop.listening()
    assert offer(1, 0.0) is None  # the fastest delivery sets the clock
    loop.tick(clock.monotonic())
    clock.advance(0.7)
    for seq in range(2, 12):
        loop.listening()
        assert offer(seq, 600.0) == "late"
        loop.tick(clock.monotonic())
        clock.advance(0.01)
    assert loop.live and not loop.engaged
    assert loop.hold_reason == LATE_SAMPLES
    assert offer(20, 10.0) is None  # on time again: nothing to explain
    loop.listening()
    loop.tick(clock.monotonic())
    assert loop.hold_reason is None


def test_a_late_sample_that_shows_the_grip_released_after_a_hold_makes_the_next_press_fresh():
    """On a loaded machine every sample may come too late to steer by; one that shows the
    grip let go after the hold still says the operator released, so the next press engages.
    A release made before the hold does not count, and a grip held all along never does."""
    from sim.robot import SimRobot

    clock = ManualClock()
    settings = ControlSettings(heartbeat_timeout=5.0, max_sample_lateness=0.2)
    loop = ControlLoop(SimRobot(), settings=settings, clock=clock)
    loop.set_holder("a")
    arm = loop.arm

    def offer(seq: int, delay_ms: float, grip: float, made_ms: float | None = None) -> str | None:
        right = {"p": [0.1, 1.2, -0.4], "q": [0, 0, 0, 1], "grip": grip, "trigger": 0.0, "buttons": [], "axes": []}
        made = made_ms if made_ms is not None else clock.time() * 1e3 - delay_ms
        return loop.submit("a", messages.parse_pose(_pose(seq=seq, t=made, hands={"right": right})))

    loop.listening()
    assert offer(1, 0.0, grip=1.0) is None  # the fastest delivery sets the clock
    assert arm.needs_release  # a start is a hold
    clock.advance(0.01)
    before_hold = clock.time() * 1e3
    clock.advance(0.05)
    loop.estop(True)  # a hold
    loop.estop(False)
    assert arm.needs_release
    # Released before the hold, arriving late after it: not a release after the hold.
    assert offer(2, 0.0, grip=0.0, made_ms=before_hold) in ("late", None)
    assert arm.needs_release
    # Held all along, late: nothing.
    clock.advance(0.7)
    assert offer(3, 600.0, grip=1.0) == "late" and arm.needs_release
    # Released after the hold, but late: the next press is a fresh one.
    clock.advance(0.7)
    assert offer(4, 600.0, grip=0.0) == "late"
    assert not arm.needs_release
