"""`training.quiet_flight`'s command: 9 s of each flight, to check that what it prints is
complete and adds up (the 0-alarm claim over 90 s is `test_detection_flights`'; the 10 minutes
are the command's to run)."""

from __future__ import annotations

import json

import pytest

from training import quiet_flight

pytestmark = [pytest.mark.slow]

CHECKS = ["critic z (eq. 16)", "critic window", "gyro/attitude NIS", "tracking", "rate-loop gain"]


def test_a_short_quiet_flight_reports_every_count_and_every_statistic(quadrotor_model_file, capsys, tmp_path):
    out = tmp_path / "quiet.json"
    assert quiet_flight.main(["--model", str(quadrotor_model_file), "--minutes", "0.15", "--json", "--out", str(out)]) == 0
    docs = json.loads(capsys.readouterr().out)
    assert docs == json.loads(out.read_text())
    assert [d["mode"] for d in docs] == ["offboard", "acro"]
    for d in docs:
        assert d["minutes_flown"] == pytest.approx(0.15, abs=1e-3)
        assert d["requests"] == d["forwarded"] + d["replaced"] + d["fallback"] + d["refused"]
        assert sum(d["alarms_by_severity"].values()) == sum(d["alarms_by_check"].values()) == d["alarms"]
        assert d["alarms_sent"] <= d["alarms"]
        assert d["critical"] == d["alarms_by_severity"].get("CRITICAL", 0)
        assert [s["check"] for s in d["statistics"]] == CHECKS
        for s in d["statistics"]:
            if s["judged"]:
                assert s["peak_over_cutoff"] == pytest.approx(s["peak"] / s["cutoff"], rel=1e-3)
                assert 0.0 < s["t_s"] <= 9.0
    offboard, acro = docs
    assert offboard["requests"] > 200 and offboard["replaced"] > 0  # hard requests over the box: some replaced
    assert offboard["fallback"] == 10  # the burst of NaN requests at 5-5.2 s, at 50 Hz
    assert acro["requests"] == 0  # the sticks fly, no offboard stream
    judged = {s["check"]: s["judged"] for s in offboard["statistics"]}
    assert all(judged[c] > 200 for c in CHECKS)  # each judged from its calibration on, and after the fallback again
    assert {s["check"]: s["judged"] for s in acro["statistics"]}["gyro/attitude NIS"] > 200


def test_the_summary_names_every_statistic_and_the_counts(quadrotor_model):
    doc = quiet_flight.quiet_flight(quadrotor_model, 0.05, "offboard")
    text = quiet_flight.summary(doc)
    assert f"{doc['requests']} requests" in text and f"CRITICAL: {doc['critical']}" in text
    for check in CHECKS:
        assert check in text
