"""MAVLink 2 signing on a link: keys, the codec's signing state, which messages may come unsigned.

pymavlink checks signatures in ``MAVLink.decode``: a signed packet with a good signature and a
fresh timestamp is accepted; an unsigned or badly signed one only if ``allow_unsigned_callback``
says so, else it is refused (``Invalid signature``; with robust parsing it comes back as bad
data). We accept unsigned only the message names the config lists, and never a setpoint.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time

from .errors import ConfigError

#: 1 Jan 2015 00:00 UTC: the epoch of MAVLink signing timestamps (10 µs units).
SIGNING_EPOCH_S = 1420070400
NEVER_UNSIGNED = ("SET_ATTITUDE_TARGET",)


def parse_key(text: str, key: str = "links.master_key") -> bytes:
    """A 32-byte secret from 64 hex digits, or the SHA-256 of a passphrase (as MAVProxy's
    ``signing setup PASSPHRASE``)."""
    if not isinstance(text, str) or not text:
        raise ConfigError(key, "an empty signing key", "64 hex digits or a passphrase")
    stripped = text.strip()
    if len(stripped) == 64:
        try:
            return bytes.fromhex(stripped)
        except ValueError:
            pass
    return hashlib.sha256(text.encode("utf-8")).digest()


def initial_timestamp(now_s: float | None = None) -> int:
    """A signing timestamp for ``now_s`` (Unix seconds), in 10 µs units since 2015."""
    now = time.time() if now_s is None else now_s
    return int(max(now - SIGNING_EPOCH_S, 0.0) * 100_000)


def message_ids(names, mavlink_module) -> set[int]:
    """Message ids of ``names`` in the pymavlink dialect module; unknown names are a ConfigError."""
    ids = set()
    for name in names:
        if name in NEVER_UNSIGNED:
            raise ConfigError("links.allow_unsigned", f"{name} may never be accepted unsigned", "telemetry names, e.g. RADIO_STATUS")
        const = getattr(mavlink_module, f"MAVLINK_MSG_ID_{name}", None)
        if const is None:
            raise ConfigError("links.allow_unsigned", f"{name!r} is not a MAVLink message name", "e.g. RADIO_STATUS, HEARTBEAT")
        ids.add(int(const))
    return ids


def setup(codec, secret: bytes, link_id: int, allow_unsigned_ids: set[int], now_s: float | None = None) -> None:
    """Sign everything ``codec`` packs and check what it parses (with `check_signature`)."""
    allowed = frozenset(allow_unsigned_ids)
    codec.signing.secret_key = secret
    codec.signing.sign_outgoing = True
    codec.signing.link_id = int(link_id) & 0xFF
    codec.signing.timestamp = initial_timestamp(now_s)
    codec.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed
    codec.check_signature = lambda msgbuf, system, component: check_signature(codec.signing, msgbuf, system, component)


def check_signature(signing, msgbuf, system: int, component: int) -> bool:
    """Whether a signed frame's signature is good and its timestamp fresh, as the MAVLink 2 signing
    rules say: newer than the last from its stream (link id, system, component), or for a new
    stream not more than a minute behind ours. Only a frame with a good signature moves a stream's
    timestamp or ours: pymavlink's own check moves the stream's before it checks the signature,
    so that one forged frame with a timestamp far ahead would lock the real sender out."""
    digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
        return False
    low, high = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
    timestamp = low + (high << 32)
    stream = (msgbuf[-13], system, component)
    last = signing.stream_timestamps.get(stream)
    if (last is not None and timestamp <= last) or (last is None and timestamp + 6000 * 1000 < signing.timestamp):
        return False
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


def refused_frame(data: bytes, reason: str) -> tuple[int, tuple[int, int], bool] | None:
    """``(message id, sender, unsigned)`` of a frame pymavlink refused for its signature (its bad
    data and reason), or ``None`` for a frame refused for anything else. A MAVLink 1 frame has no
    signature: on a signed link it is refused as unsigned."""
    if "signature" not in reason.lower() or len(data) < 10 or data[0] not in (0xFD, 0xFE):
        return None
    if data[0] == 0xFD:
        return data[7] | data[8] << 8 | data[9] << 16, (data[5], data[6]), not data[2] & 0x01
    return data[5], (data[3], data[4]), True
