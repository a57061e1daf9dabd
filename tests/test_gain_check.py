"""`mavguard.tracking.GainCheck`: the rate loop's gain fitted over a window, on a first-order lag
with seeded gyro noise (the model `sitl_mock`'s vehicle flies)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavguard.config import DetectorConfig
from mavguard.tracking import GainCheck, TrackingCheck

DT = 0.01


def flight(demand, gain=1.0, bias=(0.0, 0.0, 0.0), seed=0, settings=DetectorConfig()):
    """Feed a lag with ``gain`` times the modelled loop's through a GainCheck; its fits, per sample."""
    rng = np.random.default_rng(seed)
    check = GainCheck(settings)
    tau = np.asarray(settings.rate_time_constants_s) / gain
    w = np.zeros(3)
    read = w + rng.normal(0, settings.gyro_noise_rad_s, 3) + bias
    fits = []
    for d in demand:
        w = w + (d - w) * -np.expm1(-DT / tau)
        now = w + rng.normal(0, settings.gyro_noise_rad_s, 3) + bias
        fits.append(check.update(DT, d, read, now))
        read = now
    return check, fits


def steps(n=3000, size=1.5, every=50, seed=1):
    """Demand steps on every axis every ``every`` samples (hard flying's 0.5 s on/off at 100 Hz)."""
    rng = np.random.default_rng(seed)
    levels = rng.uniform(-size, size, (n // every + 1, 3))
    return [levels[i // every] for i in range(n)]


def test_the_modelled_loop_is_fitted_near_its_gain_and_never_alarms():
    check, fits = flight(steps())
    assert np.all(np.abs(check.gain - 1.0) < 0.1)
    stats = [f.stat for f in fits if np.isfinite(f.stat)]
    assert len(stats) > 2900 and max(stats) < check.threshold
    assert not any(f.event for f in fits)


def test_a_loop_at_a_fifth_of_its_gain_raises_after_the_first_step_and_names_the_axis_and_gain():
    demand = [np.zeros(3)] * 100 + [np.array([0.0, 1.0, 0.0])] * 100
    check, fits = flight(demand, gain=np.array([1.0, 0.2, 1.0]))
    raised = [i for i, f in enumerate(fits) if f.event == "raised"]
    assert raised and 100 <= raised[0] <= 130
    fit = fits[raised[0]]
    assert fit.axis == "pitch" and 0.1 < fit.gain < 0.35 and fit.stat > check.threshold


def test_in_a_steady_hover_a_slow_loop_cannot_be_seen():
    check, fits = flight([np.zeros(3)] * 3000, gain=0.2)
    assert not any(f.event for f in fits)
    assert max(f.stat for f in fits if np.isfinite(f.stat)) < check.threshold


def test_a_steady_gyro_offset_is_not_a_slow_loop():
    # the intercept takes a bias (the tracking check's and the NIS check's to see)
    _, fits = flight(steps(), bias=(0.2, -0.3, 0.1))
    assert not any(f.event for f in fits)


@pytest.mark.parametrize("enabled", [True, False])
def test_the_tracking_check_carries_the_fit_unless_it_is_switched_off(enabled):
    check = TrackingCheck(DetectorConfig(gain_check=enabled))
    assert (check.gain is not None) == enabled
    *_, fit = check.update(DT, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    assert fit.event is None


def test_a_gyro_step_restarts_the_fit_instead_of_reading_a_slow_loop():
    # a 0.5 rad/s roll-gyro bias from sample 1025 on (mid-hold): the loop never flew that step
    demand = steps(2000)
    bias = np.zeros((2000, 3))
    bias[1025:, 0] = 0.5
    settings = DetectorConfig()
    rng = np.random.default_rng(3)
    check, tau, w = GainCheck(settings), np.asarray(settings.rate_time_constants_s), np.zeros(3)
    read, fits = w.copy(), []
    for d, b in zip(demand, bias):
        w = w + (d - w) * -np.expm1(-DT / tau)
        now = w + rng.normal(0, settings.gyro_noise_rad_s, 3) + b
        fits.append(check.update(DT, d, read, now))
        read = now
    assert np.isnan(fits[1025].stat)  # the step itself: not fitted
    assert not any(f.event for f in fits)


def _vector_gain_fit(settings, window, dt_s, d0, w_before, w0, w1, span):
    """GainCheck's statistic and gain on 3-vectors, the formulas as numpy once computed them (its class
    docstring); ``window`` the last terms (a list, oldest first), or None after a jump. Test reference."""
    alpha = -np.expm1(-dt_s / np.asarray(settings.rate_time_constants_s, float))
    u, y, z = (d0 - w0) * alpha, w1 - w0, d0 - w_before
    var = settings.gyro_noise_rad_s ** 2 * (1.0 + (1.0 - alpha) ** 2) + (alpha * span) ** 2
    if np.any(np.abs(y) > (np.abs(d0 - w0) + span) * alpha / settings.gain_min + 6.0 * np.sqrt(var)):
        return None
    k = 1.0 / var
    window.append(np.array([k, k * z, k * u, k * y, k * z * z, k * z * u, k * z * y]))
    del window[:-settings.gain_window]
    if len(window) < settings.gain_window:
        return math.nan, math.nan
    sk, sz, su, sy, szz, szu, szy = np.sum(window, axis=0)
    szz, szu, szy = szz - sz * sz / sk, szu - sz * su / sk, szy - sz * sy / sk
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = szy / szu
        stat = np.where(szz > 0, (settings.gain_min * szu - szy) * np.sign(szu) / np.sqrt(szz), -np.inf)
    axis = int(np.argmax(stat))
    return float(stat[axis]), float(gain[axis])


def test_the_fit_on_floats_is_the_vector_formulas_bit_for_bit_over_a_seeded_flight():
    # GainCheck does its per-axis arithmetic on floats (the live path's cost); this pins it to the
    # same formulas on arrays: every statistic and gain identical, jumps and restarts included
    settings, rng = DetectorConfig(), np.random.default_rng(12)
    check, window = GainCheck(settings), []
    d, w_before, w = rng.normal(0, 0.5, 3), rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3)
    fits = 0
    for i in range(5000):
        span = np.zeros(3) if i % 3 else np.abs(rng.normal(0, 0.05, 3))
        w_next = w + (d - w) * 0.15 + rng.normal(0, 0.5 if rng.random() < 0.01 else 0.005, 3)
        got = check.update(DT, d, w, w_next, None if i % 3 else span)
        if i:
            want = _vector_gain_fit(settings, window, DT, d, w_before, w, w_next, span)
            if want is None:
                window = []
                assert math.isnan(got.stat)
            else:
                assert (got.stat, got.gain) == want or (math.isnan(got.stat) and math.isnan(want[0]))
                fits += math.isfinite(got.stat)
        w_before, w = w, w_next
        d = d + rng.normal(0, 0.2, 3) * (rng.random() < 0.1)
    assert fits > 1000


def test_the_tracking_statistic_on_floats_is_the_vector_formula_bit_for_bit_over_a_seeded_flight():
    # TrackingCheck's standardized squares, per axis on floats, against the module docstring's
    # formula on arrays, summed down the window as numpy stacks and sums them
    settings, rng = DetectorConfig(), np.random.default_rng(13)
    check, squares, n = TrackingCheck(settings), [], settings.tracking_window
    tau = np.asarray(settings.rate_time_constants_s, float)
    d, w = rng.normal(0, 0.5, 3), rng.normal(0, 0.3, 3)
    for i in range(3000):
        d_now = d + rng.normal(0, 0.2, 3) * (rng.random() < 0.2)
        w_next = w + (d - w) * 0.15 + rng.normal(0, 0.05 if rng.random() < 0.05 else 0.005, 3)
        span = None if i % 2 else np.abs(rng.normal(0, 0.05, 3))
        stat, axis, _, _ = check.update(DT, d, d_now, w, w_next, span)
        alpha = -np.expm1(-DT / tau)
        res = w_next - (w + (d - w) * alpha)
        var = (settings.gyro_noise_rad_s ** 2 * (1.0 + (1.0 - alpha) ** 2)
               + (settings.rate_tau_uncertainty * alpha * np.abs(d - w)) ** 2
               + (alpha * (np.abs(d_now - d) if span is None else span)) ** 2)
        squares = (squares + [res * res / var])[-n:]
        if len(squares) < n:
            assert math.isnan(stat)
        else:
            total = np.sum(squares, axis=0)
            assert (stat, axis) == (float(total.max()), ("roll", "pitch", "yaw")[int(np.argmax(total))])
        d, w = d_now, w_next
