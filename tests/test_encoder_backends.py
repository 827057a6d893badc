"""The encoders as backends: the probe opens each with FFmpeg here, the choice falls back
to libx264 and says why, and intra refresh heals a picture that lost frames without a
keyframe (as the periodic keyframe it replaces would)."""

import fractions

import av
import cv2
import numpy as np
import pytest

from teleop_benchmarks.quality import psnr
from teleop_server.config import VideoSettings
from teleop_webrtc import encoder_backends
from teleop_webrtc.encoder_backends import BACKENDS, SOFTWARE, choose, probe
from teleop_webrtc.encoders import LowLatencyH264Encoder


def test_libx264_opens_here_and_an_unknown_backend_is_refused():
    assert probe(SOFTWARE) is None
    assert "no such encoder backend" in probe("h264_imaginary")
    with pytest.raises(ValueError, match="--encoder must be one of"):
        choose("h264_imaginary")
    with pytest.raises(ValueError, match="encoder must be one of"):
        VideoSettings(encoder="h264_imaginary")


def test_a_hardware_encoder_that_does_not_open_here_falls_back_to_libx264_saying_why():
    """The real probe, through this machine's FFmpeg: each hardware encoder that does not
    open (no driver, no device) falls back, and the message carries FFmpeg's reason; one
    that opens is taken."""
    probed = {name: probe(name) for name, b in BACKENDS.items() if b.hardware}
    for name, why in probed.items():
        chosen = choose(name)
        assert chosen.asked == name
        if why is None:
            assert chosen.name == name and "falling back" not in chosen.message
        else:
            assert chosen.name == SOFTWARE
            assert f"{name} does not open here" in chosen.message and why in chosen.message
            assert "falling back to libx264" in chosen.message
    auto = choose("auto")
    opened = [name for name, why in probed.items() if why is None]
    assert auto.name == (opened[0] if opened else SOFTWARE)
    if not opened:
        assert "no hardware H.264 encoder opens here" in auto.message
        assert all(name in auto.message for name in probed)


def test_auto_takes_the_first_hardware_encoder_that_opens_and_stops_probing():
    probed = []

    def only_v4l2(name):
        probed.append(name)
        return None if name == "h264_v4l2m2m" else "no device"

    chosen = choose("auto", only_v4l2)
    assert chosen.name == "h264_v4l2m2m" and "falling back" not in chosen.message
    assert probed[-1] == "h264_v4l2m2m" and SOFTWARE not in probed
    assert choose("h264_nvenc", lambda name: None).name == "h264_nvenc"  # asked for, and it opens
    assert choose(SOFTWARE, lambda name: pytest.fail("libx264 needs no probe")).name == SOFTWARE


def test_every_backend_gives_its_options_for_a_low_latency_stream():
    for backend in BACKENDS.values():
        for refresh in (True, False):
            options = backend.options(2_000_000, 30, 2, refresh)
            assert options and all(isinstance(k, str) and isinstance(v, str) for k, v in options.items())
    x264 = BACKENDS[SOFTWARE].options(2_000_000, 30, 2, True)["x264-params"]
    assert "intra-refresh=1" in x264 and "keyint=30" in x264
    assert "intra-refresh" not in BACKENDS[SOFTWARE].options(2_000_000, 30, 2, False)["x264-params"]


def _moving_frames(n, w=320, h=160):
    """A textured picture sliding sideways: a decoder that lost a frame keeps its error
    until something intra-coded replaces it."""
    rng = np.random.default_rng(5)
    texture = cv2.resize(rng.integers(0, 256, (h // 4, (w + 4 * n) // 4)).astype(np.uint8), (w + 4 * n, h))
    for i in range(n):
        y = texture[:, 4 * i : 4 * i + w]
        yuv = np.concatenate([y, np.full((h // 2, w), 128, np.uint8)])
        frame = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
        frame.pts, frame.time_base = i * 3000, fractions.Fraction(1, 90000)
        yield frame, y


def _after_a_loss(intra_refresh: bool, lost=range(10, 15)) -> tuple[float, int]:
    """PSNR of the last decoded frame against its original after frames `lost` were lost
    (and no keyframe asked for), and how many keyframes the stream had."""
    enc = LowLatencyH264Encoder(fps=30, intra_refresh=intra_refresh)
    enc.target_bitrate = 3_000_000
    units: list[bytes] = []
    enc.on_access_unit = lambda _id, _frame, data: units.append(data)
    dec = av.CodecContext.create("h264", "r")
    keyframes, last, original = 0, None, None
    for i, (frame, y) in enumerate(_moving_frames(90)):
        units.clear()
        list(enc._encode_frame(frame, False))
        data = b"".join(units)
        keyframes += b"\x00\x00\x01\x65" in data or b"\x00\x00\x00\x01\x65" in data
        if i in lost:
            continue  # lost on the way, and nobody asks for a keyframe
        for decoded in dec.decode(av.Packet(data)):
            last, original = decoded.to_ndarray(format="gray"), y
    assert last is not None and original is not None
    return psnr(original, last), keyframes


def test_intra_refresh_heals_a_picture_that_lost_frames_without_a_keyframe():
    whole, _ = _after_a_loss(intra_refresh=True, lost=())
    healed, keyframes = _after_a_loss(intra_refresh=True)
    broken, _ = _after_a_loss(intra_refresh=False)
    assert keyframes == 1, "intra refresh sends the first keyframe only"
    assert healed > whole - 1.0, f"refresh waves after the loss make the picture whole ({healed:.1f} / {whole:.1f} dB)"
    assert broken < healed - 6.0, f"without it the loss stays in the picture ({broken:.1f} vs {healed:.1f} dB)"


def test_a_keyframe_asked_for_is_still_an_idr_with_intra_refresh():
    enc = LowLatencyH264Encoder(fps=30, intra_refresh=True)
    units: list[bytes] = []
    enc.on_access_unit = lambda _id, _frame, data: units.append(data)
    frames = [f for f, _ in _moving_frames(3)]
    list(enc._encode_frame(frames[0], False))
    enc._asked_keyframe_at -= 10  # long enough since the last one asked for
    units.clear()
    list(enc._encode_frame(frames[1], True))
    assert b"\x00\x00\x01\x65" in b"".join(units) or b"\x00\x00\x00\x01\x65" in b"".join(units)


def test_a_hardware_backend_in_its_own_pixel_format_gets_the_frame_converted(monkeypatch):
    """A backend that takes NV12 (Quick Sync, AMF) is handed NV12 with the frame's time
    kept; shown with libx264 asked to take NV12, which it does."""
    nv12 = encoder_backends.EncoderBackend("libx264", "x264 as NV12", "nv12", BACKENDS[SOFTWARE].options, False)
    enc = LowLatencyH264Encoder(fps=30, backend=nv12)
    seen = []
    real_encode = av.VideoCodecContext.encode

    def spy(codec, frame=None):
        if frame is not None:
            seen.append((frame.format.name, frame.pts))
        return real_encode(codec, frame)

    monkeypatch.setattr(av.VideoCodecContext, "encode", spy)
    frames = [f for f, _ in _moving_frames(2)]
    payloads = [list(enc._encode_frame(f, False)) for f in frames]
    assert seen == [("nv12", 0), ("nv12", 3000)] and all(payloads)
