"""The H.264 encoders the stream can run on: libx264 everywhere, and the hardware
encoders FFmpeg reaches where the machine has them (NVENC on an NVIDIA GPU, Quick Sync,
AMF, V4L2 mem2mem on a Jetson or a Raspberry Pi).

A hardware encoder takes the encode stage off the CPU that the control loop and the
renderer share, but whether it works is known only by opening it: the wheel's FFmpeg
lists NVENC on a machine with no NVIDIA driver. So each is probed at start with a small
frame, and the one asked for (`--encoder`, "auto" the first that opens) falls back to
libx264 with a message saying why, never to no picture.
"""

from __future__ import annotations

import fractions
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

SOFTWARE = "libx264"
# FFmpeg's numbers (AVColorSpace, AVColorRange, AVColorPrimaries, AVColorTransferCharacteristic).
BT601_MATRIX, LIMITED_RANGE, SRGB_PRIMARIES, SRGB_TRANSFER = 6, 1, 1, 13


@dataclass(frozen=True)
class EncoderBackend:
    """One FFmpeg H.264 encoder: its name, the pixel format it takes and its low-latency options.

    `options(bitrate, fps, buffer_frames, intra_refresh)` gives the codec options for one
    opening: a VBV of `buffer_frames` frames at `bitrate`, and periodic intra refresh
    (a column of intra blocks sweeping the picture each second) instead of keyframes."""

    name: str
    label: str
    pix_fmt: str
    options: Callable[[int, int, int, bool], dict]
    hardware: bool = True


def _x264(bitrate: int, fps: int, buffer_frames: int, intra_refresh: bool) -> dict:
    kbit = max(1, bitrate // 1000)
    params = f"vbv-maxrate={kbit}:vbv-bufsize={max(1, kbit // fps * buffer_frames)}"
    # Intra refresh: no periodic keyframe (a frame many times the size of the others,
    # the p99 of the stream's latency); keyint is then the refresh wave's period.
    params += f":keyint={fps}:intra-refresh=1" if intra_refresh else ":keyint=600"
    return {
        "preset": "ultrafast",
        "tune": "zerolatency",
        "level": "40",
        "profile": "baseline",
        "sliced-threads": "1",
        "forced-idr": "1",  # a keyframe asked for (a receiver's PLI) is an IDR a decoder can join at
        "x264-params": params,
    }


def _nvenc(bitrate: int, fps: int, buffer_frames: int, intra_refresh: bool) -> dict:
    options = {
        "preset": "p1",
        "tune": "ull",
        "zerolatency": "1",
        "delay": "0",
        "rc": "cbr",
        "bf": "0",
        "profile": "baseline",
        "forced-idr": "1",
        "bufsize": str(max(1, bitrate // fps * buffer_frames)),
    }
    if intra_refresh:
        options |= {"intra-refresh": "1", "g": str(fps)}
    return options


def _qsv(bitrate: int, fps: int, buffer_frames: int, intra_refresh: bool) -> dict:
    options = {"preset": "veryfast", "look_ahead": "0", "async_depth": "1", "bf": "0", "profile": "baseline"}
    if intra_refresh:
        options |= {"int_ref_type": "vertical", "int_ref_cycle_size": str(fps)}
    return options


def _amf(bitrate: int, fps: int, buffer_frames: int, intra_refresh: bool) -> dict:
    options = {
        "usage": "ultralowlatency",
        "quality": "speed",
        "rc": "cbr",
        "bf": "0",
        "profile": "constrained_baseline",
    }
    if intra_refresh:
        options["intra_refresh_mb"] = "64"
    return options


def _v4l2m2m(bitrate: int, fps: int, buffer_frames: int, intra_refresh: bool) -> dict:
    # The kernel driver's own rate control; few drivers take more than these.
    return {"num_output_buffers": "4", "num_capture_buffers": "4"}


BACKENDS: dict[str, EncoderBackend] = {
    b.name: b
    for b in (
        EncoderBackend("h264_nvenc", "NVIDIA NVENC", "yuv420p", _nvenc),
        EncoderBackend("h264_qsv", "Intel Quick Sync", "nv12", _qsv),
        EncoderBackend("h264_amf", "AMD AMF", "nv12", _amf),
        EncoderBackend("h264_v4l2m2m", "V4L2 mem2mem (Jetson, Raspberry Pi)", "yuv420p", _v4l2m2m),
        EncoderBackend(SOFTWARE, "libx264 (CPU)", "yuv420p", _x264, hardware=False),
    )
}
CHOICES = ("auto", *BACKENDS)


def open_context(
    backend: EncoderBackend, width: int, height: int, bitrate: int, fps: int, buffer_frames: int, intra_refresh: bool
):
    """An opened-to-be encoder context (PyAV opens it with the first frame)."""
    import av  # (here: the command line's help loads no codec library)

    codec: Any = av.CodecContext.create(backend.name, "w")
    codec.width, codec.height = width, height
    codec.bit_rate = bitrate
    codec.pix_fmt = backend.pix_fmt
    codec.framerate = fractions.Fraction(fps, 1)
    codec.time_base = fractions.Fraction(1, fps)
    # Said in the stream, so that a decoder turns it back into the camera's colours: the
    # frames are BT.601 limited range (as OpenCV converts them) of sRGB pictures.
    codec.colorspace, codec.color_range = BT601_MATRIX, LIMITED_RANGE
    codec.color_primaries, codec.color_trc = SRGB_PRIMARIES, SRGB_TRANSFER
    if not backend.hardware:
        codec.thread_count = 2
    codec.options = backend.options(bitrate, fps, buffer_frames, intra_refresh)
    return codec


def probe(name: str) -> str | None:
    """None when `name` opens and encodes a small frame here; otherwise why not."""
    import av

    backend = BACKENDS.get(name)
    if backend is None:
        return f"no such encoder backend (one of {', '.join(BACKENDS)})"
    try:
        av.codec.Codec(name, "w")
    except Exception:
        return "this FFmpeg is built without it"
    try:
        codec = open_context(backend, 256, 128, 1_000_000, 30, 2, True)
        frame = av.VideoFrame(256, 128, "yuv420p").reformat(format=backend.pix_fmt)
        list(codec.encode(frame))
        list(codec.encode(None))  # flush: a device that fails late fails here
    except Exception as e:  # FFmpeg's error for a missing driver or device (its words, not the options)
        return str(getattr(e, "strerror", None) or e)
    return None


@dataclass(frozen=True)
class Choice:
    """The encoder chosen at start, and what the operator should be told about it."""

    backend: EncoderBackend
    asked: str
    message: str

    @property
    def name(self) -> str:
        return self.backend.name


def choose(asked: str = "auto", probe_one: Callable[[str], str | None] = probe) -> Choice:
    """The encoder for `asked`: itself if it opens; "auto": the first hardware one that
    opens; otherwise libx264, with why the others did not."""
    if asked not in CHOICES:
        raise ValueError(f"--encoder must be one of {', '.join(CHOICES)} (got {asked!r})")
    wanted = [n for n, b in BACKENDS.items() if b.hardware] if asked == "auto" else [asked]
    failures = []
    for name in wanted:
        if name == SOFTWARE:
            break
        why = probe_one(name)
        if why is None:
            return Choice(BACKENDS[name], asked, f"video encoder: {BACKENDS[name].label} ({name})")
        failures.append(f"{name}: {why}")
    if not failures:
        return Choice(BACKENDS[SOFTWARE], asked, f"video encoder: {BACKENDS[SOFTWARE].label}")
    lead = "no hardware H.264 encoder opens here" if asked == "auto" else f"{asked} does not open here"
    return Choice(
        BACKENDS[SOFTWARE], asked, f"video encoder: {lead} ({'; '.join(failures)}); falling back to libx264 (CPU)"
    )
