"""The foot pedal's wire protocol (docs/pedal-protocol.md): framed binary messages.

Frame: 0xA5 0x5A | type u8 | length u8 | payload | CRC-16/CCITT-FALSE (u16, little
endian) over type, length and payload. The two sync bytes and the CRC let the parser
resynchronise after garbage, partial frames or a reconnect.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

SYNC = b"\xa5\x5a"
BAUD_RATE = 115200
PROTOCOL_VERSION = 1
MAX_PAYLOAD = 64

TYPE_SAMPLE = 0x01
TYPE_HELLO = 0x02

FLAG_PRESENT = 0x01  # an operator stands on the plate
FLAG_ENABLED = 0x02  # the pedal's enable switch is on

_SAMPLE = struct.Struct("<HHHhB")  # seq, toe load, heel load, rotation, flags
_HELLO = struct.Struct("<BHB16s")  # version, rate Hz, reserved, name
_PAYLOAD_SIZES = {TYPE_SAMPLE: _SAMPLE.size, TYPE_HELLO: _HELLO.size}


@dataclass(frozen=True)
class PedalSample:
    """One pedal frame: toe and heel load, foot rotation, presence and enable switches."""

    seq: int  # u16, wraps
    toe: int  # raw load toward the toes, 0..65535
    heel: int  # raw load toward the heels, 0..65535
    rotation: int  # raw foot rotation, -32768..32767 (positive: toes turned left)
    flags: int

    @property
    def present(self) -> bool:
        return bool(self.flags & FLAG_PRESENT)

    @property
    def enabled(self) -> bool:
        return bool(self.flags & FLAG_ENABLED)


@dataclass(frozen=True)
class PedalHello:
    """The pedal's greeting: firmware and protocol version, sent when it connects."""

    version: int
    rate_hz: int
    name: str


def _table():
    t = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        t.append(crc)
    return t


_CRC_TABLE = _table()


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF), table-driven."""
    crc = 0xFFFF
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


def encode_frame(msg_type: int, payload: bytes) -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise ValueError("payload too long")
    body = bytes([msg_type, len(payload)]) + payload
    return SYNC + body + struct.pack("<H", crc16(body))


def encode_sample(s: PedalSample) -> bytes:
    return encode_frame(TYPE_SAMPLE, _SAMPLE.pack(s.seq & 0xFFFF, s.toe, s.heel, s.rotation, s.flags))


def encode_hello(h: PedalHello) -> bytes:
    return encode_frame(TYPE_HELLO, _HELLO.pack(h.version, h.rate_hz, 0, h.name.encode()[:16]))


def _decode(msg_type: int, payload: bytes):
    if msg_type == TYPE_SAMPLE and len(payload) == _SAMPLE.size:
        return PedalSample(*_SAMPLE.unpack(payload))
    if msg_type == TYPE_HELLO and len(payload) == _HELLO.size:
        v, rate, _, name = _HELLO.unpack(payload)
        return PedalHello(v, rate, name.rstrip(b"\0").decode(errors="replace"))
    return None


class FrameParser:
    """Incremental parser: feed any bytes, get whole valid messages; never raises."""

    def __init__(self):
        self._buf = bytearray()
        self.frames = 0
        self.bad_frames = 0  # CRC failures and malformed frames
        self.skipped_bytes = 0  # garbage between frames

    def feed(self, data: bytes) -> list:
        self._buf += data
        out = []
        buf = self._buf
        while True:
            i = buf.find(SYNC)
            if i < 0:
                keep = 1 if buf[-1:] == SYNC[:1] else 0  # a sync split across reads
                self.skipped_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if i:
                self.skipped_bytes += i
                del buf[:i]
            if len(buf) < 4:
                break
            length = buf[3]
            expected = _PAYLOAD_SIZES.get(buf[2])
            if length > MAX_PAYLOAD or (expected is not None and length != expected):
                # A corrupted length would make us wait for bytes that belong to the next
                # frames: known types have fixed sizes, so reject it now and resync.
                self.bad_frames += 1
                del buf[:2]
                continue
            end = 4 + length + 2
            if len(buf) < end:
                break
            body = bytes(buf[2 : 4 + length])
            (crc,) = struct.unpack_from("<H", buf, 4 + length)
            if crc != crc16(body):
                self.bad_frames += 1
                del buf[:2]  # resync: look for the next sync after this one
                continue
            msg = _decode(body[0], body[2:])
            if msg is None:
                self.bad_frames += 1
            else:
                self.frames += 1
                out.append(msg)
            del buf[:end]
        return out

    def reset(self) -> None:
        self._buf.clear()
