"""MAVLink 2 signing on a link: keys, the codec's signing state, which messages may come unsigned.

pymavlink checks signatures in ``MAVLink.decode``: a signed packet with a good signature and a
fresh timestamp is accepted; an unsigned or badly signed one only if ``allow_unsigned_callback``
says so, else it is refused (``Invalid signature``; with robust parsing it comes back as bad
data). We accept unsigned only the message names the config lists, and never a setpoint.
"""

from __future__ import annotations

import hashlib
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
    """Sign everything ``codec`` packs and check what it parses."""
    allowed = frozenset(allow_unsigned_ids)
    codec.signing.secret_key = secret
    codec.signing.sign_outgoing = True
    codec.signing.link_id = int(link_id) & 0xFF
    codec.signing.timestamp = initial_timestamp(now_s)
    codec.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed
