"""Reading real flight logs: one stream of MAVLink-shaped messages on the log's clock, the raw
units ended at the reader, corrupt and truncated files counted and described, never a traceback."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest

from mavguard.errors import LogError
from mavguard.flightlog import LogStats, read_log

LOGS = Path(__file__).parent / "data" / "logs"
BIN = LOGS / "copter33_acro_flip_crash.bin"
COPTER30 = LOGS / "copter30_2013_auto_flight.tlog"
SUB = LOGS / "ardusub41_2023_rov.tlog"


def _read(path):
    stats = LogStats(str(path), "")
    return list(read_log(path, stats)), stats


def write_tlog(path, records):
    """A .tlog from ``(timestamp_s, msgbuf)`` pairs: the 8-byte big-endian microseconds and the packet."""
    with open(path, "wb") as fh:
        for ts, buf in records:
            fh.write(struct.pack(">Q", int(round(ts * 1e6))) + bytes(buf))


def raw_tlog(path, limit=None):
    """``(timestamp_s, msgbuf)`` of every packet of a .tlog, as recorded."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path))
    out = []
    while (m := conn.recv_match()) is not None and (limit is None or len(out) < limit):
        if m.get_type() != "BAD_DATA":
            out.append((m._timestamp, m.get_msgbuf()))
    conn.close()
    return out


def test_the_rov_log_reads_to_the_end_and_counts_its_four_corrupt_packets():
    msgs, stats = _read(SUB)
    assert stats.bad_messages == 4
    assert stats.unreadable is None
    assert stats.duration_s == pytest.approx(263.4, abs=0.1)
    assert stats.by_type["ATTITUDE"] == 5245
    assert [t for t, _ in msgs] == sorted(t for t, _ in msgs)


def test_dataflash_angles_are_wrapped_radians_rates_from_the_imu_and_events_become_heartbeats():
    msgs, stats = _read(BIN)
    att = [(t, m) for t, m in msgs if m["mavpackettype"] == "ATTITUDE"]
    assert len(att) == 2383 and stats.firmware.startswith("APM:Copter")
    assert all(-math.pi <= m["yaw"] < math.pi and -math.pi <= m["roll"] < math.pi for _, m in att)
    assert max(abs(m["roll"]) for t, m in att if t > 228.0) > 2.5  # inverted after the flip: wrapped, not 180+
    rates = [m for _, m in msgs if m["mavpackettype"] == "BODY_RATES"]
    assert len(rates) == 11916 and max(max(abs(m["p_rad_s"]), abs(m["q_rad_s"]), abs(m["r_rad_s"])) for m in rates) > 30.0  # the gyro saturates at 35 rad/s
    beats = [(t, m) for t, m in msgs if m["mavpackettype"] == "HEARTBEAT"]
    armed_at = next(t for t, m in beats if m["base_mode"] & 128)
    acro_at = next(t for t, m in beats if m["custom_mode"] == 1)
    assert armed_at == pytest.approx(61.15, abs=0.01) and acro_at == pytest.approx(205.75, abs=0.01)
    assert all(m["type"] == 2 for _, m in beats)
    rc = [m for _, m in msgs if m["mavpackettype"] == "RC_CHANNELS"]
    assert len(rc) == 2383 and max(m["chan2_raw"] for m in rc) > 1900
    assert stats.first_boot_s == pytest.approx(11.459) and stats.unix_time


def test_rc_channels_raw_stands_in_where_a_log_has_no_rc_channels():
    msgs, stats = _read(COPTER30)
    assert stats.by_type["RC_CHANNELS_RAW"] == 636 and "RC_CHANNELS" not in stats.by_type
    assert sum(m["mavpackettype"] == "RC_CHANNELS" for _, m in msgs) == 636


def test_timestamps_that_jump_backwards_are_counted_and_time_goes_on(tmp_path):
    records = raw_tlog(COPTER30, limit=400)
    jumped = [(ts - 30.0 if i >= 200 else ts, buf) for i, (ts, buf) in enumerate(records)]
    path = tmp_path / "jump.tlog"
    write_tlog(path, jumped)
    msgs, stats = _read(path)
    (jump,) = stats.backwards
    assert 29.0 < jump["by_s"] <= 30.0  # 30 s back, less the gap to the message before
    times = [t for t, _ in msgs]
    assert times == sorted(times)
    assert 0.0 < stats.duration_s == times[-1] < records[-1][0] - records[0][0]  # the jump does not run time back


def test_a_truncated_tlog_says_where_it_broke_off(tmp_path):
    path = tmp_path / "cut.tlog"
    path.write_bytes(COPTER30.read_bytes()[:300001])
    msgs, stats = _read(path)
    assert msgs and stats.unreadable is not None and "part-way" in stats.unreadable


def test_garbage_with_a_dataflash_name_is_described_not_raised(tmp_path, capfd):
    path = tmp_path / "noise.bin"
    path.write_bytes(bytes(range(256)) * 8)
    msgs, stats = _read(path)
    assert msgs == [] and "no message could be read" in stats.unreadable
    assert "bad header" not in capfd.readouterr().err  # pymavlink's per-byte lines are counted, not printed


def test_corrupt_bytes_inside_a_dataflash_log_are_counted_and_skipped(tmp_path):
    data = bytearray(BIN.read_bytes())
    data[1_000_000:1_000_400] = b"\xff" * 400
    path = tmp_path / "hole.bin"
    path.write_bytes(bytes(data))
    msgs, stats = _read(path)
    assert stats.bad_messages >= 1 and stats.skipped_bytes > 0
    assert stats.duration_s == pytest.approx(242.6, abs=0.1)  # read on past the hole, to the end


def test_unknown_formats_and_missing_files_are_named_errors(tmp_path):
    with pytest.raises(LogError, match=r"known formats are \.tlog .* \.bin/\.log"):
        list(read_log(tmp_path / "flight.csv"))
    with pytest.raises(LogError, match="no such file"):
        list(read_log(tmp_path / "absent.tlog"))


def test_dataflash_fields_read_from_the_elements_are_pymavlinks():
    """`flightlog.dataflash_values` gives every field of every message type of the DataFlash log exactly as
    pymavlink's DFMessage attribute does (value and type), multipliers included (ATT's angles are
    centidegrees), and the default for a field the format lacks."""
    from pymavlink import mavutil

    from mavguard.flightlog import dataflash_values

    conn = mavutil.mavlink_connection(str(BIN))
    seen, fields = {}, 0
    try:
        while (m := conn.recv_match()) is not None:
            kind = m.get_type()
            if kind == "BAD_DATA" or seen.get(kind, 0) >= 20:
                continue
            seen[kind] = seen.get(kind, 0) + 1
            names = tuple(m._fieldnames)
            got, want = dataflash_values(m, names), [getattr(m, n) for n in names]
            assert [(type(v), repr(v)) for v in got] == [(type(v), repr(v)) for v in want], kind
            assert dataflash_values(m, ("NoSuchField",), 0) == [0]
            fields += len(names)
    finally:
        conn.close()
    assert {"ATT", "IMU", "RCIN", "MODE", "MSG"} <= set(seen) and fields > 1000
