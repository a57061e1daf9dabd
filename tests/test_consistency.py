"""The sensor checks that need no critic: the gyro carrying the attitude forward (NIS, chi-square),
frozen readings, and the vehicle following its commands (tracking). Synthetic sequences from a known
body-rate history, seeded."""

from __future__ import annotations

import math

import numpy as np

from mavguard.config import DetectorConfig
from mavguard.consistency import FrozenCheck, GyroAttitudeCheck
from mavguard.tracking import TrackingCheck
from sitl_mock.vehicle import euler_from_quat, quat_from_euler, quat_multiply

DT_S = 0.01


def _tumble(n, seed, bias=0.0, bias_from=10**9, angle_noise=0.002, gyro_noise=0.005):
    """Measured Euler angles and gyro of a vehicle tumbling through flips (rates up to 3.5 rad/s)."""
    rng = np.random.default_rng(seed)
    q = quat_from_euler(0.0, 0.0, 0.0)
    out = []
    for k in range(n):
        t = k * DT_S
        w = np.array([3.5 * math.sin(1.3 * t), 2.5 * math.sin(0.7 * t + 1.0), 1.0 * math.cos(0.4 * t)])
        angles = np.array(euler_from_quat(q)) + rng.normal(0, angle_noise, 3)
        gyro = w + rng.normal(0, gyro_noise, 3) + (np.array([bias, 0.0, 0.0]) if k >= bias_from else 0.0)
        out.append((t, angles, gyro))
        # exact rotation over the step with the rate at its middle (the true rates change within it)
        wm = np.array([3.5 * math.sin(1.3 * (t + DT_S / 2)), 2.5 * math.sin(0.7 * (t + DT_S / 2) + 1.0),
                       1.0 * math.cos(0.4 * (t + DT_S / 2))])
        norm = np.linalg.norm(wm)
        s = math.sin(0.5 * norm * DT_S) / norm
        q = quat_multiply(q, (math.cos(0.5 * norm * DT_S), *(wm * s)))
    return out


def test_nis_is_chi_square_with_3_dof_through_flips_and_loops_when_nothing_is_wrong():
    check = GyroAttitudeCheck(DetectorConfig(), angle_noise_rad=0.002)
    nis = [check.update(t, a, g)[0] for t, a, g in _tumble(3000, seed=1)]
    nis = np.array([v for v in nis if math.isfinite(v)])
    print(f"NIS mean {nis.mean():.2f}, 99.9 % {np.quantile(nis, 0.999):.1f}, max {nis.max():.1f}, cutoff {check.threshold:.1f}")
    # chi-square(3) has mean 3; below it here, since the covariance counts time_boot_ms' resolution
    # (0.5 ms at these rates is about the angle noise) and these timestamps are exact
    assert 1.0 < nis.mean() < 3.5
    assert nis.max() < check.threshold
    assert not check.detector.active


def test_a_small_gyro_bias_raises_the_nis_alarm_on_its_axis_within_a_quarter_second():
    check = GyroAttitudeCheck(DetectorConfig(calibration_inputs=300), angle_noise_rad=0.002)
    onset = 1000
    events = [(k, check.update(t, a, g)) for k, (t, a, g) in enumerate(_tumble(1400, seed=2, bias=0.2, bias_from=onset))]
    raised = [(k, out[1]) for k, out in events if out[2] == "raised"]
    assert raised and raised[0][0] >= onset
    print(f"raised {(raised[0][0] - onset) * DT_S:.2f} s after the onset, axis {raised[0][1]}")
    assert (raised[0][0] - onset) * DT_S <= 0.25 and raised[0][1] == "roll"


def test_a_frozen_reading_is_flagged_after_frozen_samples_and_cleared_when_it_moves():
    check = FrozenCheck(DetectorConfig(frozen_samples=5, clear_after=3))
    rng = np.random.default_rng(0)
    live = lambda: tuple(rng.normal(0, 0.01, 6))  # noqa: E731
    assert all(check.update(live()) == (None, None) for _ in range(20))
    stuck = live()
    out = [check.update(stuck[:3] + live()[3:]) for _ in range(6)]  # the attitude freezes
    assert out[4] == ("roll", "raised") and out[:4] == [(None, None)] * 4 and check.active  # the 5th equal reading
    assert [check.update(live())[1] for _ in range(3)] == [None, None, "cleared"]
    assert FrozenCheck(DetectorConfig(frozen_samples=0)).update(stuck) == (None, None)


def _lagged(n, seed, tau=(0.05, 0.05, 0.1), disturbance=(0.0, 0.0, 0.0), from_k=10**9):
    """A first-order rate loop on a 1 kHz clock, sampled at 100 Hz; demands change every 0.25 s."""
    rng = np.random.default_rng(seed)
    tau = np.array(tau)
    w, out, demand = np.zeros(3), [], np.zeros(3)
    for k in range(n):
        if k % 25 == 0:
            demand = rng.uniform(-3.5, 3.5, 3)
        for _ in range(10):
            d = np.array(disturbance) if k >= from_k else 0.0
            w = w + (demand + d * tau - w) * -np.expm1(-0.001 / tau)
        out.append((demand.copy(), w + rng.normal(0, 0.005, 3)))
    return out


def test_the_tracking_check_is_quiet_on_a_nominal_rate_loop_and_flags_a_lost_motor():
    cfg = DetectorConfig(calibration_inputs=200)
    check = TrackingCheck(cfg)
    flight = _lagged(3000, seed=3, disturbance=(20.0, 20.0, 0.0), from_k=2000)
    events = []
    for k in range(1, len(flight)):
        (d0, w0), (d1, w1) = flight[k - 1], flight[k]
        events.append((k, check.update(DT_S, d0, d1, w0, w1)))
    raised = [(k, out) for k, out in events if out[2] == "raised"]
    assert raised and raised[0][0] >= 2000, raised[:1]
    print(f"raised {(raised[0][0] - 2000) * DT_S:.2f} s after the motor was lost: axis {raised[0][1][1]}, {raised[0][1][0]:.0f}")
    assert (raised[0][0] - 2000) * DT_S <= 0.25 and raised[0][1][1] in ("roll", "pitch")
