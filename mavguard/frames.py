"""Bad MAVLink frames from a seeded generator, for the reliability suite and ``mavguard stress``.

Each is built from a good frame packed by pymavlink (a setpoint for the offboard link, an
ATTITUDE for the flight-controller link): random bytes, a truncated frame, a wrong CRC, a wrong
length byte, an unknown message id (a well-formed frame pymavlink cannot check), and the same
message as a MAVLink 1 frame where MAVLink 2 is expected.
"""

from __future__ import annotations

import struct

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.generator.mavcrc import x25crc

KINDS = ("random", "truncated", "bad_crc", "bad_length", "unknown_id", "mavlink1")
MALFORMED = ("random", "truncated", "bad_crc", "bad_length")
"""The kinds that no parser may accept: each must be counted as a bad packet."""
UNKNOWN_ID = 0xABCDE  # no dialect defines it


def frame_crc(body: bytes, extra: int) -> bytes:
    crc = x25crc(body)
    crc.accumulate(bytes([extra]))
    return struct.pack("<H", crc.crc)


def mavlink1(msg, system: int, component: int, seq: int = 0) -> bytes:
    """``msg`` (packed once already) as a MAVLink 1 frame: the full payload, one id byte."""
    payload = bytes(msg.get_payload() or b"").ljust(msg.unpacker.size, b"\0")[:msg.unpacker.size]
    body = bytes([len(payload), seq & 0xFF, system, component, msg.id & 0xFF]) + payload
    return b"\xfe" + body + frame_crc(body, msg.crc_extra)


def unknown_id(rng: np.random.Generator, system: int, component: int) -> bytes:
    payload = rng.bytes(int(rng.integers(1, 40)))
    body = bytes([len(payload), 0, 0, 0, system, component]) + struct.pack("<I", UNKNOWN_ID)[:3] + payload
    return b"\xfd" + body + frame_crc(body, 0)


def bad_frame(kind: str, good: bytes, rng: np.random.Generator, v1: bytes, ids=(255, 190)) -> bytes:
    """One frame of ``kind`` made from ``good`` (a MAVLink 2 frame) and ``v1`` (its MAVLink 1 form)."""
    if kind == "random":
        return rng.bytes(int(rng.integers(1, 300)))
    if kind == "truncated":
        return good[:int(rng.integers(1, len(good) - 1))]
    if kind == "bad_crc":
        out = bytearray(good)
        out[-1 - int(rng.integers(0, 2))] ^= int(rng.integers(1, 256))
        return bytes(out)
    if kind == "bad_length":
        out = bytearray(good)
        out[1] = (out[1] + int(rng.integers(1, 255))) % 256
        return bytes(out)
    if kind == "unknown_id":
        return unknown_id(rng, *ids)
    if kind == "mavlink1":
        return v1
    raise ValueError(f"unknown kind {kind!r}: one of {KINDS}")


class FrameSource:
    """Seeded bad frames about one good message: ``next()`` → ``(kind, bytes)``, kinds in turn."""

    def __init__(self, make_message, system: int, component: int, seed: int = 0):
        self.codec = mavlink.MAVLink(None, system, component)
        self.make_message = make_message
        self.ids = (system, component)
        self.rng = np.random.default_rng(seed)
        self.n = 0

    def good(self) -> tuple[bytes, bytes]:
        msg = self.make_message(self.codec, self.n)
        buf = msg.pack(self.codec)
        self.codec.seq = (self.codec.seq + 1) % 256
        return bytes(buf), mavlink1(msg, *self.ids, self.n)

    def next(self) -> tuple[str, bytes]:
        kind = KINDS[self.n % len(KINDS)]
        good, v1 = self.good()
        self.n += 1
        return kind, bad_frame(kind, good, self.rng, v1, self.ids)
