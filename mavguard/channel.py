"""A link with its MAVLink codecs: how mavguard's own messages and forwarded ones are packed for it."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .link import Link, parse_connection
from .signing import message_ids, parse_key, setup


def _codec(system: int, component: int):
    codec = mavlink.MAVLink(None, system, component)
    codec.robust_parsing = True
    return codec


class Channel:
    """A link with its codecs: ``codec`` parses what the link brings and packs mavguard's own
    messages; ``resign`` (sharing the signing state) re-packs messages under another header.
    ``retry_at`` and ``delay`` are when the daemon next tries to re-open a failed link (`failed`,
    `reopen`: the first wait, then doubling up to a maximum)."""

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

    def failed(self, now: float, first_delay_s: float) -> None:
        """The link failed: close it and try again after ``first_delay_s``."""
        self.link.fail()
        self.delay = first_delay_s
        self.retry_at = now + self.delay

    def reopen(self, now: float, first_delay_s: float, max_delay_s: float) -> bool:
        """Re-open a failed link once its wait is over; True if it is open again (else the wait doubles)."""
        if self.link.is_open or now < self.retry_at:
            return False
        try:
            self.link.open()
        except Exception:  # noqa: BLE001 - any failure to open is another wait
            self.delay = min(max(self.delay * 2, first_delay_s), max_delay_s)
            self.retry_at = now + self.delay
            return False
        self.delay = 0.0
        return True

    def statustext_frames(self, chunk, vehicle: tuple[int, int] | None, vehicle_only: bool) -> list[bytes]:
        """One STATUSTEXT chunk as sent on this link: as the vehicle's own when ``vehicle`` is given
        (``alarms.source`` autopilot or both), and as mavguard's unless ``vehicle_only``."""
        message = self.codec.statustext_encode(chunk.severity, chunk.text, chunk.id, chunk.chunk_seq)
        if vehicle is None:
            return [self.pack_own(message)]
        frames = [self.pack_as_vehicle(message, vehicle)]
        return frames if vehicle_only else frames + [self.pack_own(message)]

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


def channels(links_config, master: str, outs: list[str], ids) -> list[Channel]:
    """The flight controller's channel (``master``, link id 1) and one per ``--out`` (ids 2, 3, ...),
    each with its signing key from ``links.master_key`` / ``links.out_keys``."""
    lc = links_config
    allow = message_ids(lc.allow_unsigned, mavlink)
    keys = [lc.master_key] + [lc.out_keys[i] if i < len(lc.out_keys) else None for i in range(len(outs))]
    names = ["master"] + [f"out{i + 1}" for i in range(len(outs))]
    out = []
    for i, (name, conn, key) in enumerate(zip(names, [master] + list(outs), keys)):
        secret = None if key is None else parse_key(key, "links.master_key" if i == 0 else f"links.out_keys[{i - 1}]")
        out.append(Channel(name, Link(name, parse_connection(conn, lc.baud)), "vehicle" if i == 0 else "offboard",
                           secret, i + 1, allow, ids))
    return out


def superseded(msgs: list, keep_n: int) -> set[int]:
    """Indices of the setpoints in one read that are not among their sender's newest ``keep_n``
    (``links.setpoint_queue``): the flood bound."""
    seen: dict[tuple[int, int], list[int]] = {}
    for i, msg in enumerate(msgs):
        if msg.get_type() == "SET_ATTITUDE_TARGET":
            seen.setdefault((msg.get_srcSystem(), msg.get_srcComponent()), []).append(i)
    return {i for idx in seen.values() for i in idx[:-keep_n]}
