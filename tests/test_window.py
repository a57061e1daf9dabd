"""The window check (mavguard.window): its cutoff is the exact tail of overlapping differences, it
sees a rise of white noise within a few inputs, and a slowly varying model error cancels."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from mavguard.config import DetectorConfig
from mavguard.window import WindowCheck, difference_weights, weighted_chi2_sf, window_threshold


def test_the_tail_of_one_weight_is_chi_square_and_of_the_differences_matches_a_seeded_simulation():
    for x in (5.0, 20.0, 60.0):
        assert weighted_chi2_sf(x, [1.0], 3.0) == pytest.approx(chi2.sf(x, 3), rel=1e-9)
        assert weighted_chi2_sf(x, [2.0, 2.0], 3.0) == pytest.approx(chi2.sf(x / 2.0, 6), rel=1e-9)
    rng = np.random.default_rng(7)
    e = rng.normal(size=(400_001, 3))
    d2 = (np.diff(e, axis=0) ** 2 / 2.0).sum(axis=1)
    sums = np.convolve(d2, np.ones(6), "valid")  # 6 overlapping differences, three QoIs
    x = float(np.quantile(sums, 1.0 - 1e-3))
    assert weighted_chi2_sf(x, difference_weights(6), 3.0) == pytest.approx(1e-3, rel=0.15)
    # overlapping differences have a heavier tail than chi-square with 3 W dof: the exact cutoff is higher
    assert window_threshold(6, 1e-6, True) > chi2.ppf(1.0 - 1e-6, 18) + 10.0
    assert window_threshold(6, 1e-6, False) == pytest.approx(chi2.ppf(1.0 - 1e-6, 18))


def _first_raise(check, residuals, start=0):
    for i, e in enumerate(residuals):
        if check.update(e)[2] == "raised" and i >= start:
            return i
    return None


def test_white_unit_residuals_stay_silent_and_three_times_the_noise_raises_within_a_few_inputs():
    settings = replace(DetectorConfig(), calibration_inputs=300)
    rng = np.random.default_rng(3)
    delays = []
    for _ in range(20):
        e = rng.normal(size=(600, 3))
        e[400:] *= 3.0
        check = WindowCheck(settings)
        first = _first_raise(check, e)
        assert first is not None and first >= 400
        delays.append(first - 400)
    assert np.median(delays) <= 8


def test_a_slow_model_error_cancels_in_the_differences_but_not_in_the_levels():
    rng = np.random.default_rng(4)
    t = np.arange(1000)
    slow = np.stack([4.0 * np.sin(2 * np.pi * t / 200.0)] * 3, axis=1)  # 4 expected sizes, varying over 2 s at 100 Hz
    e = slow + rng.normal(size=(1000, 3))
    calm = replace(DetectorConfig(), calibration_inputs=1)
    assert _first_raise(WindowCheck(calm), e) is None
    assert _first_raise(WindowCheck(replace(calm, window_of="levels")), e) is not None


def test_an_input_not_judged_empties_the_window():
    check = WindowCheck(replace(DetectorConfig(), calibration_inputs=1))
    for _ in range(10):
        check.update(np.zeros(3))
    assert np.isfinite(check.update(np.zeros(3))[0])
    check.update(np.full(3, np.nan))
    assert np.isnan(check.update(np.zeros(3))[0])
