"""The attitude Kalman filter through the wraps: a roll flip (roll through ±pi) and a pitch loop
(pitch over ±pi/2, where the reported Euler angles jump to the other branch), from synthetic
ATTITUDE sequences of a known body-rate history. The truth's Euler rates come from the same
body rates (sitl_mock's kinematics, independent of mavguard's)."""

from __future__ import annotations

import math

import numpy as np
from mavguard.config import EstimatorConfig
from mavguard.estimator import AttitudeEstimator
from sitl_mock.vehicle import body_to_euler_rates, euler_from_quat, quat_from_euler, quat_multiply

DT_S = 0.01


def _flight(body_rates, n, seed=0, noise_rad=0.002, start=(0.0, 0.0, 0.3)):
    """Angles (noisy, wrapped) and true Euler rates of a body-rate history held for ``n`` steps."""
    rng = np.random.default_rng(seed)
    q = quat_from_euler(*start)
    angles, truth = [], []
    for k in range(n):
        p, qr, r = body_rates(k * DT_S)
        roll, pitch, yaw = euler_from_quat(q)
        angles.append([roll, pitch, yaw])
        try:
            truth.append(body_to_euler_rates(roll, pitch, p, qr, r))
        except ValueError:
            truth.append((math.nan,) * 3)
        norm = math.sqrt(p * p + qr * qr + r * r)
        if norm > 0:
            s = math.sin(0.5 * norm * DT_S) / norm
            q = quat_multiply(q, (math.cos(0.5 * norm * DT_S), p * s, qr * s, r * s))
    noisy = np.array(angles) + rng.normal(0.0, noise_rad, (n, 3))
    noisy = (noisy + np.pi) % (2 * np.pi) - np.pi
    noisy[:, 1] = np.clip(noisy[:, 1], -np.pi / 2, np.pi / 2)
    return noisy, np.array(truth)


def _run(angles):
    est = AttitudeEstimator(EstimatorConfig(angle_noise_rad=0.002))
    rates, singular = [], []
    for k, a in enumerate(angles):
        est.step(a, None if k == 0 else DT_S)
        rates.append(est.rates)
        singular.append(est.singular)
    return np.array(rates), np.array(singular)


def test_a_roll_flip_through_pi_keeps_the_rates_within_5_percent_rms():
    angles, truth = _flight(lambda t: (3.0 if t >= 0.5 else 0.0, 0.0, 0.0), 400)
    assert np.any(np.abs(np.diff(angles[:, 0])) > 6.0)  # the reported roll wraps through ±pi
    rates, singular = _run(angles)
    settled = np.arange(len(rates)) * DT_S >= 0.8  # 0.3 s after the step in rate
    err = np.abs(rates[settled] - truth[settled])
    print(f"roll flip: worst Euler-rate error {err.max(axis=0)} rad/s (roll rate 3.0)")
    assert np.sqrt(np.mean(err ** 2, axis=0)).max() <= 0.05 * 3.0
    assert err.max() <= 0.08 * 3.0  # single samples: the angle noise alone (module docstring of the loop's test)
    assert not singular.any()


def test_a_pitch_loop_over_the_top_keeps_the_rates_within_5_percent_rms_and_says_where_it_cannot_judge():
    angles, truth = _flight(lambda t: (0.0, 2.5 if t >= 0.5 else 0.0, 0.0), 500)
    assert np.any(np.abs(np.diff(angles[:, 0])) > 3.0)  # roll and yaw jump by pi over the top
    rates, singular = _run(angles)
    judged = (np.arange(len(rates)) * DT_S >= 0.8) & ~singular
    assert singular.any() and judged.sum() > 200
    err = np.abs(rates[judged] - truth[judged])
    print(f"pitch loop: worst Euler-rate error {err.max(axis=0)} rad/s (pitch rate 2.5), "
          f"{singular.sum()} samples not judged")
    assert err.max() <= 0.08 * 2.5  # single samples: the angle noise (2 mrad at 100 Hz) alone moves them so much
    assert np.sqrt(np.mean(err ** 2, axis=0)).max() <= 0.05 * 2.5  # no roll or yaw rate made of the jump
    # the band is where |pitch| is near pi/2, and only there
    assert np.all(np.abs(angles[singular, 1]) > 1.3)
