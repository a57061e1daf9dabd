"""``mavguard replay`` over real flight logs: the daemon's Monitor on the log's clock, and a report
whose intervals agree with what the log's own IMU rates and ATT angles give through the kinematics."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from sitl_logs import merged_tlog
from test_flightlog import BIN, COPTER30, SUB, raw_tlog, write_tlog

from mavguard.cli import main
from mavguard.health import SETTLE_AFTER_SINGULAR_S
from mavguard.replay import replay_log

FLIP_STICK_S = 227.2


@pytest.fixture(scope="module")
def flip(quadrotor_model):
    return replay_log(BIN, quadrotor_model)


@pytest.fixture(scope="module")
def copter30(quadrotor_model):
    return replay_log(COPTER30, quadrotor_model)


def _outside_from_the_log(envelope_limits, until_s):
    """Armed spans where the log's IMU rates, with the ATT angles interpolated to them, pass the
    limits through the kinematics: derived here from pymavlink's records, not from mavguard."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(BIN))
    t0, att, imu, armed_s = None, [], [], None
    while (m := conn.recv_match(type=["ATT", "IMU", "EV", "MSG"])) is not None:
        t0 = m._timestamp if t0 is None else t0
        t = m._timestamp - t0
        if m.get_type() == "ATT":
            att.append((t, math.radians(m.Roll), math.radians(m.Pitch)))
        elif m.get_type() == "IMU":
            imu.append((t, m.GyrX, m.GyrY, m.GyrZ))
        elif m.get_type() == "EV" and m.Id == 10:
            armed_s = t
    conn.close()
    att, imu = np.array(att), np.array(imu)
    t = imu[:, 0]
    phi, theta = np.interp(t, att[:, 0], att[:, 1]), np.interp(t, att[:, 0], att[:, 2])
    p, q, r = imu[:, 1], imu[:, 2], imu[:, 3]
    phi_dot = p + (q * np.sin(phi) + r * np.cos(phi)) * np.tan(theta)
    theta_dot = q * np.cos(phi) - r * np.sin(phi)
    lim = envelope_limits
    out = ((np.abs(p) > lim["p_max"]) | (np.abs(phi_dot) > lim["phi_dot_max"]) | (np.abs(theta_dot) > lim["theta_dot_max"]))
    out &= (t >= armed_s) & (t < until_s)
    spans = []
    for i in np.flatnonzero(out):
        if spans and t[i] - spans[-1][1] <= 0.1:
            spans[-1][1] = t[i]
        else:
            spans.append([t[i], t[i]])
    return spans


def test_before_the_flip_the_outside_intervals_are_the_kinematics_of_the_logs_own_imu_and_att(flip):
    expected = _outside_from_the_log(flip.limits, until_s=FLIP_STICK_S)
    got = [(i["start_s"], i["end_s"]) for i in flip.intervals if i["kind"] == "outside" and i["start_s"] < FLIP_STICK_S]
    print("from the log:", [(round(a, 3), round(b, 3)) for a, b in expected], "report:", got)
    assert len(got) == len(expected) == 3
    for (a, b), (c, d) in zip(expected, got):
        assert c == pytest.approx(a, abs=0.025) and d == pytest.approx(b, abs=0.025)
    # the three the issue names: a pitch reversal, one sample, an ACRO roll
    assert got[0][0] == pytest.approx(115.03, abs=0.05) and got[0][1] == pytest.approx(115.25, abs=0.05)
    assert got[1][0] == pytest.approx(218.6, abs=0.05) and got[2][0] == pytest.approx(221.6, abs=0.05)


def test_each_excursion_before_the_flip_is_flagged_or_the_report_says_why_not(flip):
    before = [i for i in flip.intervals if i["kind"] == "outside" and i["start_s"] < FLIP_STICK_S]
    for i in before:
        assert i["armed"]
        assert i["flagged"] or ("debounce" in i["why"] or "too low to judge" in i["why"]), i
    reversal = before[0]
    assert not reversal["flagged"] and "debounce" in reversal["why"]  # 0.22 s: 2 of the monitor's 9.9 Hz samples
    assert reversal["qois_at_peak"][2] == pytest.approx(-3.35, abs=0.1)  # theta_dot, the README's ~3.3 rad/s


def test_the_flip_is_flagged_within_half_a_second_of_the_full_pitch_stick(flip):
    flip_iv = next(i for i in flip.intervals if i["kind"] == "outside" and i["start_s"] >= FLIP_STICK_S - 0.5)
    assert abs(flip_iv["start_s"] - FLIP_STICK_S) <= 0.5 and flip_iv["flagged"]
    assert abs(flip_iv["alarm"]["t_s"] - FLIP_STICK_S) <= 0.5 and flip_iv["alarm"]["sent"]
    outside = [a for a in flip.alarms if a.kind == "outside" and a.send]
    # the measured excursion, after 5 judged samples at 9.9 Hz; the pitch passes ±90° on the way, where
    # the Euler rates are not judged (a NOTICE says so) until SETTLE_AFTER_SINGULAR_S after the band
    singular = [a for a in flip.alarms if a.kind == "singular"]
    assert singular and FLIP_STICK_S < singular[0].t_s < outside[0].t_s
    assert outside and abs(outside[0].t_s - FLIP_STICK_S) <= 0.6 + SETTLE_AFTER_SINGULAR_S
    assert flip.armed == [[pytest.approx(61.147, abs=0.01), pytest.approx(242.602, abs=0.01)]]
    assert any("no disarm" in n for n in flip.notes)
    from mavguard.report import document, summary

    json.dumps(document(flip), allow_nan=False)  # gimbal lock in the tumble leaves no NaN in the JSON
    assert "flagged by 'envelope' at 227.22 s" in summary(document(flip))


def test_skipping_the_selectors_per_sample_work_in_a_dataflash_log_changes_no_event(flip, quadrotor_model):
    from mavguard.replay import ReplaySettings

    full = replay_log(BIN, quadrotor_model, settings=ReplaySettings(prepare_selector="always"))
    assert [e.record() for e in flip.events] == [e.record() for e in full.events] and flip.events


def test_copter30_raises_no_alarm_while_disarmed_though_carried_past_90_degrees_roll(copter30):
    (armed,) = copter30.armed
    assert armed[0] == pytest.approx(137.9, abs=0.1) and armed[1] == pytest.approx(472.3, abs=0.1)
    tl = copter30.timeline
    carried = (tl["t_s"] >= 480.0) & (tl["t_s"] <= 483.5)
    assert np.nanmax(np.abs(tl["roll"][carried])) > math.radians(90.0)
    assert any(i["kind"] == "outside" and not i["armed"] and 480.0 <= i["start_s"] <= 484.0 for i in copter30.intervals)
    sent_disarmed = [a for a in copter30.alarms if a.send and not armed[0] <= a.t_s <= armed[1]]
    assert all(a.kind == "link" for a in sent_disarmed), sent_disarmed  # the telemetry stopping at ~510 s
    assert not [a for a in copter30.alarms if a.send and armed[1] < a.t_s < 500.0]  # disarm to well past the carry


def test_a_log_slower_than_the_daemons_attitude_age_says_so_once_instead_of_alarming_stale(copter30):
    """copter30's ATTITUDE comes at ~5.8 Hz, most intervals beyond the daemon's 0.2 s: one statement
    that setpoints cannot be judged, and "stale" only for a gap of 2.5 median intervals."""
    st = copter30.staleness
    assert st["setpoints_judgeable"] is False and st["armed_gap_share"] > 0.5 and st["daemon_stale_alarms"] > 100
    assert st["replay_stale_after_s"] > st["daemon_max_age_s"] == 0.2
    stale = [a for a in copter30.alarms if a.kind == "stale"]
    assert len(stale) <= 3, stale
    dt = np.diff(copter30.samples["t_s"])
    for a in stale:  # each one a real gap in the log, longer than replay's policy
        i = np.searchsorted(copter30.samples["t_s"], a.t_s) - 1
        assert dt[i] > st["replay_stale_after_s"]
    assert sum("too low to judge the setpoints" in n for n in copter30.notes) == 1


def test_the_rov_replays_to_the_end_and_its_report_counts_the_corrupt_packets(quadrotor_model):
    r = replay_log(SUB, quadrotor_model)
    assert r.stats.bad_messages == 4 and r.stats.duration_s == pytest.approx(263.4, abs=0.1)
    assert r.samples["t_s"][-1] == pytest.approx(263.4, abs=0.2)
    assert [a.kind for a in r.alarms if a.send] == ["mismatch"]  # MAV_TYPE 12, a submarine: not the model's
    assert r.staleness["setpoints_judgeable"] is True and r.staleness["replay_stale_after_s"] == 0.2  # 20 Hz: the daemon's own rule


def test_an_attitude_stream_at_one_hertz_is_too_low_to_judge(quadrotor_model, tmp_path):
    from pymavlink import mavutil

    keep, last = [], -math.inf
    for ts, buf in raw_tlog(COPTER30):
        if mavutil.mavlink.MAVLink(None).parse_char(bytes(buf)).get_type() == "ATTITUDE":
            if ts - last < 1.0:
                continue
            last = ts
        keep.append((ts, buf))
    path = tmp_path / "slow.tlog"
    write_tlog(path, keep)
    r = replay_log(path, quadrotor_model)
    assert r.attitude_rate_hz == pytest.approx(1.0, abs=0.2)
    assert any("too low to judge" in n for n in r.notes) and r.slow_spans
    assert r.staleness["replay_stale_after_s"] == pytest.approx(2.5, abs=0.3) and not [a for a in r.alarms if a.kind == "stale"]
    assert any("too low to judge the setpoints" in n for n in r.notes)


def test_cli_writes_the_report_and_json_with_the_design_keys(quadrotor_model_file, tmp_path, capsys):
    out = tmp_path / "one"
    assert main(["replay", str(SUB), "--model", str(quadrotor_model_file), "--out", str(out), "--json"]) == 0
    def no_nan(name):
        raise AssertionError(f"{name} in the JSON document")

    doc = json.loads(capsys.readouterr().out, parse_constant=no_nan)
    for key in ("log", "duration_s", "messages", "bad_messages", "armed", "intervals", "alarms"):
        assert key in doc
    assert all({"t_s", "kind", "severity", "text"} <= set(a) for a in doc["alarms"])
    assert all({"start_s", "end_s", "kind"} <= set(i) and i["kind"] in ("outside", "near") for i in doc["intervals"])
    assert doc["bad_messages"] == 4 and doc["clock"]["t0_unix_s"] == pytest.approx(1683220541.055, abs=0.01)
    for name in ("report.json", "timeline.csv", "timeline.png", "decisions.jsonl"):
        assert (out / name).stat().st_size > 0
    assert json.loads((out / "report.json").read_text(), parse_constant=no_nan)["alarms"] == doc["alarms"]
    header = (out / "timeline.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["t_s", "boot_s"] and "margin" in header


def test_cli_over_several_logs_writes_one_report_each_and_an_index(quadrotor_model_file, tmp_path, capsys):
    short = tmp_path / "short.tlog"
    short.write_bytes(COPTER30.read_bytes()[:300001])  # and a truncated one: the report of what was read
    out = tmp_path / "many"
    assert main(["replay", str(SUB), str(short), "--model", str(quadrotor_model_file), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "ardusub41_2023_rov.tlog" in text and "part-way through a packet" in text and "index" in text
    index = json.loads((out / "index.json").read_text())["reports"]
    assert [r["log"] for r in index] == ["ardusub41_2023_rov.tlog", "short.tlog"]
    assert (out / "short" / "report.json").exists() and (out / "ardusub41_2023_rov" / "timeline.png").exists()


def test_cli_names_the_known_formats_for_an_unknown_one(quadrotor_model_file, tmp_path, capsys):
    bad = tmp_path / "flight.ulg"
    bad.write_bytes(b"ULog\x01")
    assert main(["replay", str(bad), "--model", str(quadrotor_model_file)]) == 2
    err = capsys.readouterr().err
    assert ".tlog" in err and ".bin/.log" in err and "Traceback" not in err


@pytest.mark.integration
@pytest.mark.slow
def test_a_recorded_sitl_flight_replays_to_the_decisions_the_monitor_gave_on_its_messages(quadrotor_model, tmp_path):
    """The reference: the Monitor fed pymavlink's own message objects from the same .tlog in file
    order on the simulated clock, as tests/test_daemon_lockstep.py drives it, with the same 0.1 s
    tick. Replay (flightlog's dicts, its clock) must decide every setpoint and raise every alarm
    the same way at the same times."""
    from pymavlink import mavutil

    from mavguard.replay import make_monitor

    path = merged_tlog(Path(__file__).parent / "data" / "daemon" / "gyro_bias_60s.yaml", tmp_path)
    monitor, ref, last_tick, t0 = make_monitor(quadrotor_model), [], -math.inf, None
    conn = mavutil.mavlink_connection(str(path))
    while (msg := conn.recv_match(type=["ATTITUDE", "HEARTBEAT", "RC_CHANNELS", "SET_ATTITUDE_TARGET"])) is not None:
        t0 = msg._timestamp if t0 is None else t0
        t_s = msg._timestamp - t0
        origin = "offboard" if msg.get_type() == "SET_ATTITUDE_TARGET" else "vehicle"
        ref += monitor.on_message(msg, t_s, origin)
        if t_s - last_tick >= 0.1:
            last_tick = t_s
            ref += monitor.tick(t_s)
    conn.close()
    got = replay_log(path, quadrotor_model)
    expected = [e.record() for e in ref]
    assert [e.record() for e in got.events] == expected
    kinds = {r["event"] for r in expected}
    actions = {r["action"] for r in expected if r["event"] == "decision"}
    faults = [r for r in expected if r["event"] == "alarm" and r["kind"] in ("fault", "sensor")]
    print(f"{len(expected)} records, decisions {sorted(actions)}, fault alarms at {[r['t_s'] for r in faults]}")
    assert kinds == {"decision", "alarm"} and "forward" in actions and faults  # the flight exercised both halves
    assert all(20.0 <= r["t_s"] <= 20.5 for r in faults[:1])  # the injected gyro bias at 20 s
