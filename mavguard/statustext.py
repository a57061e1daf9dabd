"""STATUSTEXT alarms: severity by kind, MAVLink's 50-character chunks, per-kind rate limits.

A text of at most 50 bytes goes in one message with ``id = 0``. A longer one is split into
50-byte chunks sharing a non-zero ``id`` with ``chunk_seq`` 0, 1, ...; a chunk shorter than 50
bytes ends the text, so a text whose length is a multiple of 50 ends with an empty chunk
(MAVLink 2 ``STATUSTEXT`` extension fields). Pure: no pymavlink here, the daemon packs.
"""

from __future__ import annotations

from dataclasses import dataclass

TEXT_BYTES = 50

# MAV_SEVERITY
EMERGENCY, ALERT, CRITICAL, ERROR, WARNING, NOTICE, INFO, DEBUG = range(8)
SEVERITY_NAMES = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")
"""Each MAV_SEVERITY's name, by its value."""

#: Severity of each alarm kind mavguard raises.
SEVERITY = {
    "fault": CRITICAL,            # eq. 16: the critic and the sensors disagree
    "fault_cleared": NOTICE,
    "sensor": CRITICAL,           # the gyro and the attitude sequence disagree (no critic needed)
    "sensor_cleared": NOTICE,
    "tracking": CRITICAL,         # the vehicle does not follow its offboard body rates
    "tracking_cleared": NOTICE,
    "frozen": CRITICAL,           # a sensor repeats one reading exactly: stuck
    "frozen_cleared": NOTICE,
    "singular": NOTICE,           # pitch near ±90°: Euler rates not judged
    "replaced": WARNING,          # a setpoint was changed by the selector
    "fallback": ERROR,            # nothing safe was found near a setpoint: fallback sent
    "unchecked": ERROR,           # a setpoint could not be checked (stale, NaN, box, sender...)
    "signing": ERROR,             # an unsigned or badly signed setpoint on a signed link
    "blocked": WARNING,           # a setpoint kind the config blocks
    "mismatch": CRITICAL,         # model and vehicle/config do not fit together
    "envelope": NOTICE,           # the pilot's demand would leave the envelope
    "outside": WARNING,           # the measured state is outside the envelope
    "stale": ERROR,               # telemetry stopped while armed
    "foreign": WARNING,           # ATTITUDE from a system that is not the vehicle (spoofing?)
    "link": ERROR,                # a link dropped or came back
    "info": INFO,                 # start, stop
}


def severity_of(kind: str) -> int:
    return SEVERITY.get(kind, WARNING)


@dataclass(frozen=True)
class Chunk:
    severity: int
    text: bytes
    """At most 50 bytes (the packer pads with NUL)."""
    id: int
    chunk_seq: int


def chunks(text: str, severity: int, text_id: int) -> list[Chunk]:
    """The STATUSTEXT messages that carry ``text``. ``text_id`` (1..65535) groups long ones.
    A NUL would end the text at the receiver (the field is NUL-padded): it is sent as a space."""
    data = text.replace("\0", " ").encode("utf-8", errors="replace")
    if len(data) <= TEXT_BYTES:
        return [Chunk(severity, data, 0, 0)]
    if not 1 <= text_id <= 0xFFFF:
        raise ValueError(f"text_id must be in 1..65535, got {text_id}")
    parts = [data[i: i + TEXT_BYTES] for i in range(0, len(data), TEXT_BYTES)]
    if len(parts[-1]) == TEXT_BYTES:
        parts.append(b"")
    if len(parts) > 256:
        raise ValueError("a STATUSTEXT can carry at most 256 chunks")
    return [Chunk(severity, p, text_id, i) for i, p in enumerate(parts)]


def join(received: list[Chunk]) -> str:
    """The text back from its chunks (any order), as a receiver would reassemble it."""
    ordered = sorted(received, key=lambda c: c.chunk_seq)
    return b"".join(c.text.rstrip(b"\0") for c in ordered).decode("utf-8", errors="replace")


class RateLimiter:
    """At most one alarm of each kind per ``min_interval_s`` (per-kind overrides allowed).

    Suppressed alarms are counted so the next one that goes out can say how many were held back.
    """

    def __init__(self, min_interval_s: float = 1.0, per_kind: dict | None = None):
        if min_interval_s < 0:
            raise ValueError("min_interval_s must be >= 0")
        self.min_interval_s = float(min_interval_s)
        self.per_kind = {k: float(v) for k, v in (per_kind or {}).items()}
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def allow(self, kind: str, t_s: float) -> tuple[bool, int]:
        """Whether an alarm of ``kind`` may go out at ``t_s``, and how many were held back before it."""
        interval = self.per_kind.get(kind, self.min_interval_s)
        last = self._last.get(kind)
        if last is not None and t_s - last < interval:
            self._held[kind] = self._held.get(kind, 0) + 1
            return False, 0
        self._last[kind] = t_s
        return True, self._held.pop(kind, 0)


class TextIds:
    """Non-zero ids for chunked texts, wrapping at 65535."""

    def __init__(self):
        self._next = 1

    def next(self) -> int:
        value = self._next
        self._next = value % 0xFFFF + 1
        return value
