"""The foot pedal: protocol fuzzing, a real pty end to end, calibration, mapping."""

import os
import struct
import time

import pytest
from helpers import wait_for
from hypothesis import given, settings
from hypothesis import strategies as st

from pedal.calibration import calibrate
from pedal.emulator import PROFILES, PedalEmulator, stance
from pedal.mapping import Calibration, MappingConfig, sample_to_velocity, thumbstick_to_velocity
from pedal.protocol import SYNC, FrameParser, PedalHello, PedalSample, crc16, encode_hello, encode_sample
from pedal.reader import PedalReader

samples = st.builds(
    PedalSample,
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFF),
    st.integers(-32768, 32767),
    st.integers(0, 255),
)


def test_crc_is_ccitt_false():
    assert crc16(b"123456789") == 0x29B1


def test_round_trip_sample_and_hello():
    p = FrameParser()
    s = PedalSample(7, 1000, 2000, -300, 3)
    h = PedalHello(1, 100, "pedal")
    assert p.feed(encode_hello(h) + encode_sample(s)) == [h, s]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_raise_and_never_yield_bad_frames(data):
    p = FrameParser()
    for msg in p.feed(data):
        # Anything accepted must re-encode to bytes present in the input (its CRC held).
        enc = encode_sample(msg) if isinstance(msg, PedalSample) else encode_hello(msg)
        assert enc in data


@settings(max_examples=200, deadline=None)
@given(
    st.lists(samples, min_size=1, max_size=20),
    st.lists(st.binary(max_size=30), min_size=1, max_size=20),
    st.integers(1, 50),
)
def test_valid_frames_are_recovered_after_garbage_in_any_chunking(frames, garbage, chunk):
    stream = b""
    for i, f in enumerate(frames):
        g = garbage[i % len(garbage)].replace(SYNC[:1], b"")  # garbage without sync bytes
        stream += g + encode_sample(f)
    p = FrameParser()
    got = []
    for k in range(0, len(stream), chunk):
        got += p.feed(stream[k : k + chunk])
    assert got == frames


@settings(max_examples=200, deadline=None)
@given(samples, st.integers(0, 14), st.integers(1, 255))
def test_corrupted_frame_is_rejected_and_the_next_one_recovered(s, pos, flip):
    bad = bytearray(encode_sample(s))
    bad[pos] ^= flip
    good = PedalSample((s.seq + 1) & 0xFFFF, 1, 2, 3, 1)
    p = FrameParser()
    got = p.feed(bytes(bad) + encode_sample(good))
    assert got[-1] == good
    assert s not in got[:-1] or bytes(bad) == encode_sample(s)


def test_truncated_frame_then_reconnect():
    p = FrameParser()
    s = PedalSample(1, 2, 3, 4, 3)
    assert p.feed(encode_sample(s)[:7]) == []
    p.reset()  # what the reader does on reconnect
    assert p.feed(encode_sample(s)) == [s]


def test_oversized_length_is_a_bad_frame():
    p = FrameParser()
    junk = SYNC + bytes([1, 200]) + b"\0" * 10
    s = PedalSample(9, 1, 1, 1, 1)
    assert p.feed(junk + encode_sample(s)) == [s]
    assert p.bad_frames >= 1


CFG = MappingConfig()
CAL = Calibration.default()


def _sample(forward, turn, present=True, enabled=True):
    toe, heel, rot, pres = stance(forward, turn, present)
    return PedalSample(0, toe, heel, rot, (1 if pres else 0) | (2 if enabled else 0))


def test_mapping_dead_band_limits_and_zero_cases():
    assert sample_to_velocity(_sample(0.0, 0.0), 0.0, CAL, CFG) == (0.0, 0.0)
    assert sample_to_velocity(_sample(0.05, 0.05), 0.0, CAL, CFG) == (0.0, 0.0)  # in the dead band
    v, w = sample_to_velocity(_sample(1.0, 0.0), 0.0, CAL, CFG)
    assert v == pytest.approx(CFG.max_forward)
    v, w = sample_to_velocity(_sample(-1.0, 1.0), 0.0, CAL, CFG)
    assert v == pytest.approx(-CFG.max_backward) and w == pytest.approx(CFG.max_yaw_rate)
    assert sample_to_velocity(_sample(1.0, 0.0, present=False), 0.0, CAL, CFG) == (0.0, 0.0)
    assert sample_to_velocity(_sample(1.0, 0.0, enabled=False), 0.0, CAL, CFG) == (0.0, 0.0)
    assert sample_to_velocity(_sample(1.0, 0.0), CFG.timeout + 0.01, CAL, CFG) == (0.0, 0.0)
    assert sample_to_velocity(None, 0.0, CAL, CFG) == (0.0, 0.0)
    half, _ = sample_to_velocity(_sample(0.5, 0.0), 0.0, CAL, CFG)
    assert 0 < half < 0.5 * CFG.max_forward  # the response curve is gentle near neutral


def test_thumbstick_fallback_uses_the_same_mapping():
    assert thumbstick_to_velocity(0.0, -1.0, CFG) == pytest.approx((CFG.max_forward, 0.0))
    assert thumbstick_to_velocity(-1.0, 0.0, CFG) == pytest.approx((0.0, CFG.max_yaw_rate))
    assert thumbstick_to_velocity(0.02, 0.03, CFG) == (0.0, 0.0)


def test_through_a_real_pty_unplug_stops_and_replug_reconnects(tmp_path):
    link = tmp_path / "pedal"
    emu = PedalEmulator(PROFILES["forward"], rate_hz=100, link=link).start()
    reader = PedalReader(str(link)).start()
    try:
        assert wait_for(lambda: reader.latest()[0] is not None)
        s, age = reader.latest()
        assert sample_to_velocity(s, age, CAL, CFG) == pytest.approx((CFG.max_forward, 0.0))
        emu.close()  # pull the device
        t_pull = time.monotonic()
        assert wait_for(lambda: sample_to_velocity(*reader.latest(), CAL, CFG) == (0.0, 0.0), CFG.timeout + 0.5)
        assert time.monotonic() - t_pull <= CFG.timeout + 0.25  # the timeout plus polling slack
        emu = PedalEmulator(lambda t: stance(-1.0, 0.0), rate_hz=100, link=link).start()  # plug back in
        assert wait_for(lambda: sample_to_velocity(*reader.latest(), CAL, CFG)[0] < 0, 5.0)
        assert reader.stats.connects >= 2 and reader.stats.disconnects >= 1
    finally:
        reader.stop()
        emu.close()


def test_garbage_on_the_line_is_counted_and_survived(tmp_path):
    emu = PedalEmulator(PROFILES["neutral"], rate_hz=100, link=tmp_path / "p").start()
    reader = PedalReader(emu.path).start()
    try:
        assert wait_for(lambda: reader.latest()[0] is not None)
        good = encode_sample(PedalSample(1, 1, 1, 1, 3))
        emu.send_raw(os.urandom(200) + good[:-1] + bytes([good[-1] ^ 0xFF]))
        assert wait_for(lambda: reader.stats.bad_frames + reader.stats.skipped_bytes > 0)
        n = reader.stats.frames
        assert wait_for(lambda: reader.stats.frames > n + 10)
    finally:
        reader.stop()
        emu.close()


def test_missing_device_is_a_clear_error_not_a_crash(tmp_path):
    reader = PedalReader(str(tmp_path / "nothing-here")).start()
    try:
        assert wait_for(lambda: reader.stats.last_error != "")
        assert "nothing-here" in reader.stats.last_error
        assert reader.latest() == (None, float("inf"))
    finally:
        reader.stop()


def test_calibration_round_trip(tmp_path):
    """Calibrate on a scripted operator whose ranges differ from the defaults."""
    phase = {"now": "neutral"}
    stances = {
        "neutral": (0.1, 0.05),
        "toes": (0.7, 0.05),
        "heels": (-0.6, 0.05),
        "left": (0.1, 0.6),
        "right": (0.1, -0.5),
    }
    emu = PedalEmulator(lambda t: stance(*stances[phase["now"]]), rate_hz=100, link=tmp_path / "p").start()
    reader = PedalReader(emu.path).start()
    try:
        assert wait_for(lambda: reader.latest()[0] is not None)
        cal = calibrate(reader, "officer-a", prompt=lambda p, text: phase.update(now=p), seconds=0.4, settle=0.1)
    finally:
        reader.stop()
        emu.close()
    path = tmp_path / "officer-a.json"
    cal.save(path)
    cal = Calibration.load(path)
    assert cal.operator == "officer-a"
    assert sample_to_velocity(_sample(*stances["neutral"]), 0.0, cal, CFG) == (0.0, 0.0)
    v, _ = sample_to_velocity(_sample(*stances["toes"]), 0.0, cal, CFG)
    assert v == pytest.approx(CFG.max_forward, rel=1e-3)
    _, w = sample_to_velocity(_sample(*stances["left"]), 0.0, cal, CFG)
    assert w == pytest.approx(CFG.max_yaw_rate, rel=1e-3)


def test_struct_layout_is_documented_size():
    frame = encode_sample(PedalSample(0, 0, 0, 0, 0))
    assert len(frame) == 2 + 2 + 9 + 2
    assert struct.unpack("<H", frame[-2:])[0] == crc16(frame[2:-2])


def test_every_single_byte_corruption_is_rejected_and_the_next_frame_recovered_at_once():
    s = PedalSample(513, 30000, 9000, -1200, 3)
    good = PedalSample(514, 1, 2, 3, 1)
    frame = encode_sample(s)
    for pos in range(len(frame)):
        for flip in range(1, 256):
            bad = bytearray(frame)
            bad[pos] ^= flip
            p = FrameParser()
            assert p.feed(bytes(bad) + encode_sample(good)) == [good], (pos, flip)
