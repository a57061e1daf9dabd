"""Fault detection in closed-loop lockstep flights (`training.flights`): the daemon's Monitor on the
simulator's clock, so every number here is exact and independent of the machine's load.

- Hard flying without a fault raises no CRITICAL alarm: 90 s of an aggressive offboard companion
  over the whole trained box (replaced and fallback requests included, steps, sweeps, holds at the
  box's edge) and 40 s of ACRO sticks (steps, a roll flip, a pitch loop, a sweep).
- Every fault kind sitl_mock injects is detected within 0.5 s by the check that should see it
  (`training.detection_bench` measures the same over seeds).
"""

from __future__ import annotations

import math

import pytest

from training.detection_bench import trial
from training.flights import acro_scenario, fly, hard_requests, offboard_scenario
from training.quiet_flight import hook

pytestmark = [pytest.mark.slow]


def test_hard_offboard_flying_without_a_fault_raises_no_critical_alarm(quadrotor_model):
    flight = fly(offboard_scenario(90.0, seed=3), quadrotor_model, requests=hard_requests(90.0, seed=3))
    health = flight.monitor.health
    assert not health.detector.calibrating and not health.gyro_check.detector.calibrating
    # requests over the whole box: since the edge look-ahead (filter.edge_guard) holds a request that would
    # leave the box inside it by a replacement, this flight may see no fallback at all
    assert flight.decisions["replace"] > 300 and flight.decisions["forward"] > 1000
    assert [a.text for a in flight.critical()] == []


def test_acro_flips_and_loops_without_a_fault_raise_no_fault_and_say_where_they_cannot_judge(quadrotor_model):
    flight = fly(acro_scenario(40.0, seed=3), quadrotor_model)
    assert [a.text for a in flight.critical()] == []
    singular = [a for a in flight.alarms if a.kind == "singular"]
    assert singular and all("not judged" in a.text for a in singular)  # the pitch loops pass ±90°
    rolls = [r["true"]["roll_rad"] for r in flight.truth if r["kind"] == "state"]
    assert max(rolls) > 3.0 and min(rolls) < -3.0  # the flips went through ±pi


class LateStream:
    """The live test's scripted moment: a gentle stream at 50 Hz and, at 7.001 s (after the
    calibration), a request the filter replaces by a fast roll; the stream's next setpoint comes
    ``late_ms`` after it, inside one ATTITUDE interval, so the vehicle flies the replacement that
    long (a daemon late with its next decision under load). Called every physics tick (1 kHz)."""

    def __init__(self, late_ms: int, t0_ms: int):
        self.t0_ms, self.t1_ms = t0_ms, t0_ms + late_ms

    def __call__(self, t_s, angles_rad):
        ms = round(t_s * 1000)
        if ms == self.t0_ms:
            return (3.8, 0.0, 0.3)
        if ms == self.t1_ms or (ms % 20 == 0 and ms >= 1000):
            return (0.15 * math.sin(2 * math.pi * t_s / 4), 0.1 * math.cos(2 * math.pi * t_s / 4), 0.0)
        return None


@pytest.mark.parametrize("late_ms,t0_ms", [(6, 7001), (6, 7003), (3, 7005)])
def test_a_replacement_flown_a_few_ms_before_the_stream_goes_on_raises_no_fault(quadrotor_model, late_ms, t0_ms):
    """The rates remember a command in force for a few ms for a few rate-loop time constants
    (``Health._remember``); before, the window check alarmed 60 ms later (chi2 258-292 > 78 at
    6 ms late, 82 at 3 ms), as the live test did once in ten CI runs."""
    from dataclasses import replace

    from mavguard.config import DetectorConfig
    from mavguard.monitor import MonitorSettings

    peaks = []
    settings = MonitorSettings(detector=replace(DetectorConfig(), calibration_inputs=250))  # the live test's
    flight = fly(offboard_scenario(7.5, seed=3), quadrotor_model, settings, requests=LateStream(late_ms, t0_ms), rate_hz=1000.0,
                 watch=lambda monitor: peaks.extend(hook(monitor)))
    assert flight.decisions["replace"] == 1
    flown = [r for r in flight.truth if r["kind"] == "setpoint" and abs(r["t_s"] - t0_ms / 1000) < 1e-9]
    assert len(flown) == 1 and flown[0]["p_rad_s"] > 1.0  # the vehicle flew the fast replacement
    window = next(p for p in peaks if p.name == "critic window")
    assert window.judged > 200  # calibrated by 7 s, and judging through the moment
    assert [a.text for a in flight.critical()] == []
    assert window.ratio < 0.5, window.record()


CASES = [  # (kind, size, flying, the first alarm's text has all the words of one of)
    # a bias's onset is a step in the gyro the vehicle was not commanded to make: the window check
    # (a jump in the roll rate p's residual) or the tracking check may see that first; the NIS check
    # names the gyro/attitude disagreement
    ("gyro bias (roll)", 0.2, "gentle", ("NIS roll", "not following roll", "critic window p")),
    ("gyro bias (roll)", 0.2, "hard", ("NIS roll", "not following roll", "critic window p")),
    ("stuck gyro (all)", 0.0, "hard", ("gyro p frozen",)),
    ("frozen attitude (all)", 0.0, "gentle", ("attitude roll frozen",)),
    ("gyro drift (roll)", 1.0, "gentle", ("NIS roll", "not following roll", "critic window p")),
    ("attitude drift (pitch)", 0.2, "gentle", ("NIS pitch",)),
    ("gyro noise (all)", 10.0, "gentle", ("not following", "critic window")),
    ("attitude noise (all)", 10.0, "gentle", ("NIS",)),
    ("dropout", 0.0, "gentle", ("stale",)),
    ("spoof", 0.0, "gentle", ("ATTITUDE from 42:1 ignored",)),  # no CRITICAL: the spoofed stream is ignored
    ("motor lost", 20.0, "hard", ("not following", "critic window")),
    # a sluggish rate loop: its gain fitted over the window (tracking.GainCheck) is plainly low as
    # the demand changes; the tracking check's residuals and the window's differences grow too. In
    # gentle flying the roll and pitch demands change by a few tenths of a rad/s at most, and in a
    # steady hover not at all: there a weak loop is not seen (the bench measures how often)
    ("rate-loop gain drop (roll, pitch)", 0.2, "hard", ("not following", "critic window")),
]


@pytest.mark.parametrize("kind,size,flying,text", CASES, ids=[f"{v[0]}-{v[2]}" for v in CASES])
def test_each_fault_kind_is_detected_within_half_a_second(quadrotor_model_file, kind, size, flying, text):
    result = trial(str(quadrotor_model_file), kind, size, flying, seed=0)
    print(result)
    assert result["false_alarms"] == 0
    assert result["delay_s"] is not None and 0.0 <= result["delay_s"] <= 0.5
    assert any(all(word in result["alarm"].split() for word in t.split()) for t in text)
