"""A link with its MAVLink codecs: how mavguard's own messages and forwarded ones are packed for it."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .link import Link
from .signing import setup


def _codec(system: int, component: int):
    codec = mavlink.MAVLink(None, system, component)
    codec.robust_parsing = True
    return codec


class Channel:
    """A link with its codecs: ``codec`` parses what the link brings and packs mavguard's own
    messages; ``resign`` (sharing the signing state) re-packs messages under another header.
    ``retry_at`` and ``delay`` are when the daemon next tries to re-open a failed link."""

    def __init__(self, name: str, link: Link, role: str, key: bytes | None, link_id: int, allow_unsigned: set[int], ids):
        self.name, self.link, self.role, self.key = name, link, role, key
        self.codec = _codec(*ids)
        self.resign = _codec(*ids)
        if key is not None:
            setup(self.codec, key, link_id, allow_unsigned)
            self.resign.signing = self.codec.signing
        self.datagrams = link.endpoint.kind in ("udpin", "udpout")
        """Each read is one datagram of whole frames (UDP), not a piece of a byte stream."""
        self.retry_at = 0.0
        self.delay = 0.0
        self.voice = _codec(*ids)
        """Packs the vehicle's messages under its ids in this link's own sequence (``alarms.source: autopilot``)."""
        if key is not None:
            self.voice.signing = self.codec.signing
        self.voice_from: int | None = None
        """The vehicle's last sequence number forwarded as it came: the renumbered sequence carries on from it."""

    def parse(self, data: bytes) -> tuple[list, int]:
        """``(messages, bad)``: the messages in ``data``, and 1 if pymavlink failed on it or, on UDP,
        bytes were left over. A datagram holds whole frames: what is left is a truncated frame (or
        a length byte that lies), and waiting for the next datagram would let it swallow a good frame."""
        codec, bad = self.codec, 0
        try:
            msgs = codec.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a bad packet is counted, never fatal
            msgs, bad = [], 1
        if self.datagrams and codec.buf_len() > 0:
            codec.buf, codec.buf_index, codec.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2
            bad = 1
        return msgs, bad

    def pack_own(self, msg) -> bytes:
        """``msg`` under mavguard's ids and this link's next sequence number."""
        buf = msg.pack(self.codec)
        self.codec.seq = (self.codec.seq + 1) % 256
        return buf

    def pack_as(self, msg, request) -> bytes:
        """``msg`` under the ids of ``request``'s sender, numbered as the message after it."""
        codec = self.resign
        codec.srcSystem, codec.srcComponent = request.get_srcSystem(), request.get_srcComponent()
        codec.seq = (request.get_seq() + 1) % 256
        return msg.pack(codec)

    def forwarded(self, msg) -> bytes:
        """The bytes ``msg`` came as; on a signed link, the same message under its own header,
        signed for this link (a message pymavlink cannot re-pack goes as it came)."""
        buf = msg.get_msgbuf()
        if self.key is not None and msg.get_type() != "UNKNOWN" and bytes(buf[:1]) == b"\xfd":
            codec = self.resign
            codec.srcSystem, codec.srcComponent, codec.seq = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()
            try:
                buf = msg.pack(codec)
            except Exception:  # noqa: BLE001
                pass
        return bytes(buf)

    def pack_as_vehicle(self, msg, vehicle: tuple[int, int]) -> bytes:
        """``msg`` under the vehicle's (sysid, compid), numbered in this link's own sequence of the
        vehicle's messages, so an alarm slipped in leaves no gap or repeat a ground station counts as loss."""
        codec = self.voice
        if self.voice_from is not None:
            codec.seq, self.voice_from = (self.voice_from + 1) % 256, None
        codec.srcSystem, codec.srcComponent = vehicle
        buf = msg.pack(codec)
        codec.seq = (codec.seq + 1) % 256
        return bytes(buf)
