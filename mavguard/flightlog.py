"""Flight logs as one stream of MAVLink-shaped messages on the log's own clock.

``read_log(path)`` opens a telemetry log (.tlog) or an ArduPilot DataFlash log (.bin/.log) through
pymavlink's readers and yields ``(t_s, msg)``: ``t_s`` in seconds since the first timestamped
message (as ../shared/logs/README.md counts them), ``msg`` a dict with ``mavpackettype``,
``src_system``, ``src_component`` and the fields under pymavlink's names and units, which is what
``Monitor.on_message`` takes. Raw log units end here:

- .tlog: ATTITUDE, HEARTBEAT, RC_CHANNELS (RC_CHANNELS_RAW, renamed, in a log that has no
  RC_CHANNELS) and SET_ATTITUDE_TARGET pass as recorded.
- DataFlash: ATT (degrees, wrapped to ±pi as rad) with the latest IMU GyrX/Y/Z (rad/s) as
  body rates becomes ATTITUDE; RCIN becomes RC_CHANNELS; MODE, EV (armed 10, disarmed 11) and ARM
  become a HEARTBEAT whenever one changes and once a second; each IMU sample also comes as a
  ``BODY_RATES`` record (mavguard's own, not MAVLink) for the timeline.

``LogStats`` counts what was read, what was corrupt, and the timestamps that went backwards
(``t_s`` is kept monotonic: a backwards jump continues from the previous time).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
from collections import Counter
from dataclasses import dataclass, field

from .errors import LogError

FORMATS = {".tlog": "tlog", ".bin": "dataflash", ".log": "dataflash"}
TLOG_TYPES = ["ATTITUDE", "HEARTBEAT", "RC_CHANNELS", "RC_CHANNELS_RAW", "SET_ATTITUDE_TARGET", "BAD_DATA"]
DATAFLASH_TYPES = ["ATT", "IMU", "RCIN", "MODE", "EV", "ARM", "MSG"]
#: DataFlash event ids (ArduPilot's LogEvent): ARMED, DISARMED.
EV_ARMED, EV_DISARMED = 10, 11
MAV_TYPE_QUADROTOR, MAV_TYPE_GENERIC = 2, 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_MODE_FLAG_SAFETY_ARMED = 128
#: the source ids given to a DataFlash log's synthesized messages (the flight controller's)
DATAFLASH_SOURCE = (1, 1)
#: a timestamp after this many seconds since 1970 is a UNIX time (2001); before it, time since boot
UNIX_AFTER_S = 1.0e9


@dataclass
class LogStats:
    """What a reader saw: counts by type, corrupt packets, backwards timestamps, the clock."""

    path: str
    format: str
    messages: int = 0
    bad_messages: int = 0
    bad_examples: list = field(default_factory=list)
    backwards: list = field(default_factory=list)
    by_type: Counter = field(default_factory=Counter)
    first_timestamp: float | None = None
    unix_time: bool = False
    first_boot_s: float | None = None
    duration_s: float = 0.0
    unreadable: str | None = None
    """Why reading stopped before the end of the file (a truncated or damaged log), or ``None``."""
    firmware: str | None = None
    skipped_bytes: int = 0
    """bytes of a DataFlash log that were not part of any message"""
    skipped_at: int = -2
    receive_errors: int = 0
    """pymavlink's own count of receive errors (a corrupt packet can count more than once)."""

    def unix_s(self, t_s: float) -> float | None:
        """The UNIX time of log time ``t_s`` where the log knows it, else ``None``."""
        if not self.unix_time or self.first_timestamp is None:
            return None
        return self.first_timestamp + t_s + sum(b["by_s"] for b in self.backwards if b["t_s"] <= t_s)

    def record(self) -> dict:
        return {"format": self.format, "messages": self.messages, "bad_messages": self.bad_messages,
                "bad_examples": self.bad_examples[:5], "backwards_timestamps": self.backwards,
                "by_type": dict(sorted(self.by_type.items())), "unix_time_known": self.unix_time,
                "first_unix_s": self.first_timestamp if self.unix_time else None,
                "first_boot_s": self.first_boot_s, "duration_s": round(self.duration_s, 6),
                "unreadable": self.unreadable, "firmware": self.firmware,
                "receive_errors": self.receive_errors, "skipped_bytes": self.skipped_bytes}


def log_format(path) -> str:
    """``tlog`` or ``dataflash`` from the file name, as pymavlink chooses its reader."""
    ext = os.path.splitext(str(path))[1].lower()
    if ext not in FORMATS:
        raise LogError(path, f"unknown log format {ext or '(no extension)'!r}: known formats are "
                             ".tlog (MAVLink telemetry) and .bin/.log (ArduPilot DataFlash)")
    return FORMATS[ext]


class _Clock:
    """Log time since the first timestamp, kept monotonic; backwards jumps are counted."""

    def __init__(self, stats: LogStats):
        self.stats = stats
        self.shift = 0.0
        self.last: float | None = None

    def __call__(self, timestamp: float) -> float:
        st = self.stats
        if st.first_timestamp is None:
            st.first_timestamp = timestamp
            st.unix_time = timestamp > UNIX_AFTER_S
        t = timestamp - st.first_timestamp + self.shift
        if self.last is not None and t < self.last:
            st.backwards.append({"t_s": round(self.last, 6), "by_s": round(self.last - t, 6)})
            self.shift += self.last - t
            t = self.last
        self.last = t
        st.duration_s = t
        return t


def read_log(path, stats: LogStats | None = None):
    """Yield ``(t_s, msg)`` over the log at ``path``; fill ``stats`` (a ``LogStats``) as it goes.

    Raises ``LogError`` if the file cannot be opened or is of an unknown format; a log that breaks
    off part way ends the stream and says why in ``stats.unreadable``.
    """
    fmt = log_format(path)
    if not os.path.isfile(path):
        raise LogError(path, "no such file")
    if stats is None:
        stats = LogStats(str(path), fmt)
    from pymavlink import mavutil

    noise = io.StringIO()
    try:
        # the DataFlash reader indexes the file here; its compiled indexer writes a line per bad
        # byte to the process's stderr, which is caught and counted instead
        with _fd2_into(noise):
            conn = mavutil.mavlink_connection(str(path))
        _skipped(noise, stats)
    except Exception as exc:  # pymavlink raises anything from struct.error to IndexError on a bad header
        raise LogError(path, f"pymavlink cannot open it as {fmt}: {exc}") from exc
    reader = _tlog if fmt == "tlog" else _dataflash
    try:
        yield from reader(conn, stats)
        if stats.messages == 0 and stats.unreadable is None:
            stats.unreadable = f"no message could be read: is it a {fmt} log?"
    finally:
        try:
            conn.close()
        except Exception:  # closing a half-read file must not hide why reading stopped
            pass


@contextlib.contextmanager
def _fd2_into(sink: io.StringIO):
    """File descriptor 2 (and ``sys.stderr``) into ``sink`` for the duration."""
    import sys
    import tempfile

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            with contextlib.redirect_stderr(sink):
                yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            sink.write(tmp.read().decode("utf-8", "replace"))


def _next(conn, types, stats, noise: io.StringIO):
    """The next message of ``types``; pymavlink's DataFlash reader prints a line per bad byte,
    which goes to ``noise`` (and is counted) instead of stderr (``contextlib.redirect_stderr``'s
    swap, written out: this runs once a message)."""
    import sys

    saved, sys.stderr = sys.stderr, noise
    try:
        return conn.recv_match(type=types)
    except Exception as exc:  # a truncated or damaged file: stop here and say so
        stats.unreadable = f"reading stopped after {stats.messages} messages: {type(exc).__name__}: {exc}"
        return None
    finally:
        sys.stderr = saved


def _skipped(noise: io.StringIO, stats: LogStats) -> None:
    """Count DataFlash's ``bad header 0x.. at OFFSET`` lines: one corrupt region per run of offsets."""
    text = noise.getvalue()
    if not text:
        return
    noise.seek(0)
    noise.truncate()
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 5 and parts[:2] == ["bad", "header"] and parts[-2] == "at" and parts[-1].isdigit():
            offset = int(parts[-1])
            if offset != stats.skipped_at + 1:
                stats.bad_messages += 1
                if len(stats.bad_examples) < 5:
                    stats.bad_examples.append(f"unreadable bytes from offset {offset}")
            stats.skipped_at = offset
            stats.skipped_bytes += 1


def _tlog(conn, stats):
    clock = _Clock(stats)
    has_rc = False
    noise = io.StringIO()
    while (m := _next(conn, TLOG_TYPES, stats, noise)) is not None:
        kind = m.get_type()
        if kind == "BAD_DATA":
            stats.bad_messages += 1
            if len(stats.bad_examples) < 5:
                stats.bad_examples.append(str(getattr(m, "reason", "bad data")))
            continue
        stats.messages += 1
        stats.by_type[kind] += 1
        t_s = clock(m._timestamp)
        if kind == "RC_CHANNELS_RAW":
            if has_rc:
                continue
            kind = "RC_CHANNELS"
        elif kind == "RC_CHANNELS":
            has_rc = True
        msg = m.to_dict()
        msg["mavpackettype"] = kind
        msg["src_system"], msg["src_component"] = m.get_srcSystem(), m.get_srcComponent()
        if kind == "ATTITUDE" and stats.first_boot_s is None:
            stats.first_boot_s = m.time_boot_ms / 1000.0 - t_s
        yield t_s, msg
    # with a type filter pymavlink drops corrupt packets without a BAD_DATA: its own count says how many
    stats.receive_errors = int(getattr(conn.mav, "total_receive_errors", 0) or 0)
    stats.bad_messages = max(stats.bad_messages, stats.receive_errors)
    left = conn.mav.buf_len() if hasattr(conn.mav, "buf_len") else 0
    if left and stats.unreadable is None:
        stats.unreadable = f"the log ends part-way through a packet ({left} bytes left over)"


def _wrap(deg: float) -> float:
    rad = math.radians(deg)
    return (rad + math.pi) % (2.0 * math.pi) - math.pi


_MISSING = object()
_PLAIN: dict = {}


def _plain_field(fmt, name: str, apply_multiplier: bool):
    """How ``DFMessage.__getattr__`` turns element ``i`` of a plain numeric field into its value:
    ``(i, type, divisor, multiplier)``; ``_MISSING`` for no such field, ``None`` for a field it
    treats otherwise (strings, arrays, ``M``), which is read through ``getattr``."""
    i = fmt.colhash.get(name)
    if i is None:
        return _MISSING
    typ, mul = fmt.msg_types[i], fmt.msg_mults[i]
    if fmt.format[i] in "aMZnN" or typ not in (int, float):
        return None
    if mul is None or not apply_multiplier:
        return i, typ, None, None
    return (i, typ, 1 / mul, None) if 0.0 < mul < 1.0 else (i, typ, None, mul)  # its division, its product


def dataflash_values(m, names: tuple, default=_MISSING) -> list:
    """``[getattr(m, n, default) for n in names]`` of a DataFlash message, the same values by the
    same operations as ``DFMessage.__getattr__`` (which costs a few microseconds a field), from
    the message's elements."""
    key = (m.fmt, names, m._apply_multiplier)
    spec = _PLAIN.get(key)
    if spec is None:
        spec = _PLAIN[key] = tuple(_plain_field(m.fmt, n, m._apply_multiplier) for n in names)
    elements, out = m._elements, []
    for name, how in zip(names, spec):
        if how is None or how is _MISSING:
            out.append(getattr(m, name) if default is _MISSING else getattr(m, name, default))
            continue
        i, typ, divisor, mul = how
        v = typ(elements[i])
        if divisor is not None:
            v /= divisor
        elif mul is not None:
            v *= mul
        out.append(v)
    return out


_GYRO = ("GyrX", "GyrY", "GyrZ")
_ANGLES = ("Roll", "Pitch", "Yaw")
_RC = tuple(f"C{i}" for i in range(1, 15))
_RC_KEYS = tuple(f"chan{i}_raw" for i in range(1, 15))


def _time_field(m) -> tuple[str, float]:
    """The boot-time field of a DataFlash message type and its scale to seconds."""
    names = getattr(m, "_fieldnames", ())
    if "TimeUS" in names:
        return "TimeUS", 1e-6
    return ("TimeMS", 1e-3) if "TimeMS" in names else ("", 0.0)


def _dataflash(conn, stats):
    clock = _Clock(stats)
    sysid, compid = DATAFLASH_SOURCE
    mav_type, armed, mode = MAV_TYPE_GENERIC, False, 0
    gyro = (0.0, 0.0, 0.0)
    last_hb = -math.inf
    time_fields: dict[str, tuple[str, float]] = {}

    def heartbeat():
        return {"mavpackettype": "HEARTBEAT", "src_system": sysid, "src_component": compid, "type": mav_type,
                "autopilot": MAV_AUTOPILOT_ARDUPILOTMEGA, "base_mode": MAV_MODE_FLAG_SAFETY_ARMED if armed else 0,
                "custom_mode": mode, "system_status": 4 if armed else 3, "mavlink_version": 3}

    noise = io.StringIO()
    while (m := _next(conn, DATAFLASH_TYPES, stats, noise)) is not None:
        _skipped(noise, stats)
        kind = m.get_type()
        if kind == "BAD_DATA":
            stats.bad_messages += 1
            continue
        stats.messages += 1
        stats.by_type[kind] += 1
        t_s = clock(m._timestamp)
        name, scale = time_fields.get(kind) or time_fields.setdefault(kind, _time_field(m))
        boot_s = dataflash_values(m, (name,))[0] * scale if name else math.nan
        if stats.first_boot_s is None and kind != "MSG" and name:
            stats.first_boot_s = boot_s - t_s
        changed = False
        if kind == "IMU":
            gx, gy, gz = dataflash_values(m, _GYRO)
            gyro = (float(gx), float(gy), float(gz))
            yield t_s, {"mavpackettype": "BODY_RATES", "src_system": sysid, "src_component": compid,
                        "boot_s": boot_s, "p_rad_s": gyro[0], "q_rad_s": gyro[1], "r_rad_s": gyro[2]}
            continue
        if kind == "ATT":
            roll, pitch, yaw = dataflash_values(m, _ANGLES)
            yield t_s, {"mavpackettype": "ATTITUDE", "src_system": sysid, "src_component": compid,
                        "time_boot_ms": int(round(boot_s * 1000.0)), "roll": _wrap(roll), "pitch": _wrap(pitch),
                        "yaw": _wrap(yaw), "rollspeed": gyro[0], "pitchspeed": gyro[1], "yawspeed": gyro[2]}
        elif kind == "RCIN":
            msg = {"mavpackettype": "RC_CHANNELS", "src_system": sysid, "src_component": compid,
                   "time_boot_ms": int(round(boot_s * 1000.0)), "chancount": 14, "rssi": 255}
            for key, v in zip(_RC_KEYS, dataflash_values(m, _RC, 0)):
                msg[key] = int(v or 0)
            yield t_s, msg
        elif kind == "MSG":
            text = str(getattr(m, "Message", ""))
            if stats.firmware is None and ("Copter" in text or "ArduSub" in text or "Plane" in text or "Rover" in text):
                stats.firmware = text
                mav_type = MAV_TYPE_QUADROTOR if "Copter" in text else MAV_TYPE_GENERIC
                changed = True
        elif kind == "MODE":
            mode, changed = int(getattr(m, "ModeNum", getattr(m, "Mode", 0))), True
        elif kind == "EV" and int(m.Id) in (EV_ARMED, EV_DISARMED):
            armed, changed = int(m.Id) == EV_ARMED, True
        elif kind == "ARM":
            armed, changed = bool(int(getattr(m, "ArmState", 0))), True
        if changed or t_s - last_hb >= 1.0:
            last_hb = t_s
            yield t_s, heartbeat()
    _skipped(noise, stats)
