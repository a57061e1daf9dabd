"""The fault detector (eq. 16-17): calibration, debounce, hysteresis."""

from __future__ import annotations

import numpy as np
import pytest

from mavguard.config import DetectorConfig
from mavguard.detector import FaultDetector, SensorCheck, model_cutoff


def _run(det, errs):
    return [(i, ev) for i, e in enumerate(errs) if (ev := det.update(e)) is not None]


def test_cutoff_is_recalibrated_to_mean_plus_k_sigma():
    rng = np.random.default_rng(0)
    errs = np.abs(rng.normal(0.05, 0.01, 200))
    det = FaultDetector(1.0, DetectorConfig(calibration_inputs=200, k_sigma=3.0))
    assert det.cutoff == 1.0 and det.calibrating
    _run(det, errs)
    assert not det.calibrating
    assert det.cutoff == pytest.approx(errs.mean() + 3.0 * errs.std(ddof=1))


def test_model_cutoff_from_error_stats():
    assert model_cutoff({"mean_weighted_err": 0.1, "sigma_err": 0.02}, 2.0) == pytest.approx(0.14)
    with pytest.raises(ValueError, match="error_stats"):
        model_cutoff({}, 2.0)


def test_one_noisy_sample_is_not_a_fault_but_a_run_is():
    det = FaultDetector(0.1, DetectorConfig(calibration_inputs=5, debounce=3, clear_after=4))
    _run(det, [0.01] * 5)
    cutoff = det.cutoff
    events = _run(det, [0.01, 10 * cutoff + 1, 0.01, 0.01])
    assert events == [] and not det.active
    events = _run(det, [1.0, 1.0, 1.0, 1.0])
    assert events == [(2, "raised")] and det.active


def test_fault_clears_only_after_errors_stay_low():
    det = FaultDetector(0.1, DetectorConfig(calibration_inputs=1, debounce=2, clear_after=3, min_cutoff_reward=0.1))
    det.update(0.0)
    assert _run(det, [1.0, 1.0]) == [(1, "raised")]
    # below the cutoff but not below clear_ratio * cutoff: hysteresis keeps it raised
    assert _run(det, [0.09] * 10) == []
    assert _run(det, [0.01, 0.01, 1.0, 0.01, 0.01, 0.01]) == [(5, "cleared")]
    assert not det.active


def test_no_alarm_while_calibrating_unless_asked():
    quiet = FaultDetector(0.1, DetectorConfig(calibration_inputs=10, debounce=1))
    assert _run(quiet, [5.0] * 9) == []
    eager = FaultDetector(0.1, DetectorConfig(calibration_inputs=10, debounce=1, alarm_while_calibrating=True))
    assert _run(eager, [5.0] * 3) == [(0, "raised")]


def test_floor_keeps_a_quiet_calibration_from_hair_triggering():
    det = FaultDetector(0.5, DetectorConfig(calibration_inputs=3, min_cutoff_reward=0.05))
    _run(det, [0.01, 0.01, 0.01])
    assert det.cutoff == pytest.approx(0.05)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="debounce: 0 is out of range"):
        DetectorConfig(debounce=0)
    with pytest.raises(ValueError, match="initial cutoff"):
        FaultDetector(float("nan"))


def test_the_sensor_check_has_its_own_k_and_floor_and_never_alarms_while_calibrating():
    cfg = DetectorConfig(calibration_inputs=20, debounce=1, k_sigma=100.0, min_cutoff_reward=5.0,
                         sensor_k_sigma=2.0, sensor_min_cutoff_rad_s=0.3, alarm_while_calibrating=True)
    check = SensorCheck(cfg)
    assert check.cutoff == 0.3
    assert _run(check, [2.0] * 19) == []  # calibrating, whatever alarm_while_calibrating says
    rng = np.random.default_rng(1)
    check = SensorCheck(cfg)
    errs = np.abs(rng.normal(1.0, 0.1, 20))
    _run(check, errs)
    assert check.cutoff == pytest.approx(max(0.3, errs.mean() + 2.0 * errs.std(ddof=1)))
    quiet = SensorCheck(cfg)
    _run(quiet, [0.01] * 20)
    assert quiet.cutoff == 0.3  # the rad/s floor, not the critic's reward floor
    assert _run(quiet, [0.5]) == [(0, "raised")]
