"""Fault detection over a 60 s flight, exactly: the simulator in lockstep, the Monitor replayed
over what it sent (its .tlog) plus the setpoints its scripted companion flew (from the ground
truth), in simulated time. The Monitor is the code ``mavguard run`` uses; only the clock differs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mavguard.monitor import Alarm, Monitor
from mavguard.statustext import CRITICAL

DATA = Path(__file__).parent / "data" / "daemon"
pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _replay(model, scenario: Path, tmp_path: Path, seed: int = 5):
    truth, tlog = tmp_path / "truth.jsonl", tmp_path / "run.tlog"
    subprocess.run([sys.executable, "-m", "sitl_mock", "--lockstep", "--scenario", str(scenario), "--seed", str(seed),
                    "--truth", str(truth), "--record", str(tlog)], check=True, capture_output=True, timeout=120)
    from pymavlink import mavutil

    records = [json.loads(line) for line in truth.read_text().splitlines()]
    setpoints = [r for r in records if r["kind"] == "setpoint"]
    faults = [r for r in records if r["kind"] == "fault" and r["phase"] == "start"]
    monitor = Monitor(model)
    alarms, i = [], 0
    conn = mavutil.mavlink_connection(str(tlog))
    while (msg := conn.recv_match()) is not None:
        t_s = msg._timestamp  # lockstep: simulated seconds since the start
        while i < len(setpoints) and setpoints[i]["t_s"] <= t_s:
            r = setpoints[i]
            i += 1
            monitor.on_message({"mavpackettype": "SET_ATTITUDE_TARGET", "src_system": r["sysid"],
                                "src_component": r["compid"], **r["fields"]}, r["t_s"], "offboard")
        alarms += [a for a in monitor.on_message(msg, t_s, "vehicle") if isinstance(a, Alarm)]
    conn.close()
    return monitor, alarms, faults


def test_gyro_fault_is_flagged_critical_within_half_a_second_and_cleared(quadrotor_model, tmp_path):
    """The bias's onset is a gyro step the vehicle was not commanded to make (the tracking check, and
    the window check: a jump of the roll rate's residual); the NIS check names the gyro/attitude
    disagreement on the roll axis. All clear after it. The window check sees changes, not offsets:
    it clears while the bias stays and sees its end (the step back) again."""
    monitor, alarms, faults = _replay(quadrotor_model, DATA / "gyro_bias_60s.yaml", tmp_path)
    (fault,) = faults
    end_s = fault["end_s"]  # as scheduled: the first tick at or after it applies the end
    critical = [a for a in alarms if a.severity <= CRITICAL]
    assert critical, "the fault was not detected"
    delay = critical[0].t_s - fault["t_s"]
    print(f"detection delay {delay:.3f} s: " + "; ".join(f"{a.t_s:.2f} {a.text}" for a in critical))
    assert 0.0 <= delay <= 0.5 and critical[0].send
    window = [a for a in critical if a.text.startswith("MG FAULT critic window")]
    assert all(fault["t_s"] <= a.t_s <= fault["t_s"] + 0.5 for a in critical if a not in window)
    assert all(fault["t_s"] <= a.t_s <= fault["t_s"] + 0.5 or end_s <= a.t_s <= end_s + 0.5 for a in window)
    for family in {a.kind for a in critical}:
        raised = 1 + sum(a.t_s >= end_s for a in window) if family == "fault" else 1
        assert [a.kind for a in alarms if a.kind.startswith(family)] == [family, f"{family}_cleared"] * raised


def test_nominal_minute_with_the_same_seed_raises_no_fault(quadrotor_model, tmp_path):
    monitor, alarms, _ = _replay(quadrotor_model, DATA / "nominal_60s.yaml", tmp_path)
    health = monitor.health
    assert not health.detector.calibrating and not health.gyro_check.detector.calibrating  # both were live
    assert monitor.counters["forwarded"] > 2000
    assert [a.text for a in alarms if a.severity <= CRITICAL] == []


def test_the_nis_check_flags_the_failing_gyro_within_half_a_second_on_its_axis_and_clears(quadrotor_model, tmp_path):
    """The gyro against the attitude sequence: no critic involved, so it holds for any model."""
    monitor, alarms, faults = _replay(quadrotor_model, DATA / "gyro_bias_60s.yaml", tmp_path)
    (fault,) = faults
    events = [a for a in alarms if a.kind.startswith("sensor")]
    assert [a.kind for a in events] == ["sensor", "sensor_cleared"]
    delay = events[0].t_s - fault["t_s"]
    print(f"NIS check: {events[0].text!r} {delay:.3f} s after the fault (cutoff {monitor.health.gyro_check.detector.cutoff:.1f})")
    assert 0.0 <= delay <= 0.5 and events[0].severity == CRITICAL and events[0].send
    assert events[0].text.endswith(" roll")
