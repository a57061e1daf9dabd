"""``mavguard stress`` end to end, small: its JSON report has every figure and they hold."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from daemon_peers import ROOT

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.realtime]


def test_mavguard_stress_reports_the_figures(quadrotor_model_file):
    proc = subprocess.run([sys.executable, "-m", "mavguard.cli", "stress", "--model", str(quadrotor_model_file),
                           "--frames", "600", "--minutes", "0.05", "--json"], cwd=ROOT, capture_output=True, text=True,
                          timeout=280)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout)
    bb = r["bad_bytes"]
    assert bb["crashes"] == 0 and bb["unchecked_at_vehicle"] == 0
    assert bb["offboard"]["frames"] == bb["vehicle"]["frames"] == 600
    assert bb["bad_packets_counted"] >= bb["offboard"]["malformed"] + bb["vehicle"]["malformed"]
    assert all(a["rate"] == 1.0 for a in r["security"]["attacks"].values())
    f = r["faults"]
    assert f["telemetry_stops"]["forwarded_when_stale"] == 0 and f["telemetry_stops"]["first_stale_at_age_s"] >= 0.2  # stale is age > 0.2 s; the log rounds ages to 0.1 ms
    assert f["flood"]["decisions"] == f["flood"]["received"] and f["kill_restart"]["broken_frames_at_vehicle"] == 0
    held = r["held_request"]
    assert held["switches_replace_fallback"] == 0 and held["max_roll_rad"] < held["box_roll_rad"]
    soak = r["soak"]
    assert soak["setpoints_received"] == soak["decisions_logged"] == soak["setpoints_sent"]
