"""The health checks' per-sample maths over rows of samples: what depends only on a sample and the
Kalman filter's output for it, for many samples in one numpy call each.

`Health.finish_batch` runs in three passes: the estimator, sample by sample (`Health._step`);
`evaluate` here, over all of them at once: the envelope margin of the measured QoIs (eq. 3) and,
where the fault detector judges, eq. 16's input ``a`` (DESIGN.md's fault detection), whether it
lies in the box, the critic's ``rbar(a)``, and the standardized statistic with its expected size
(`mavguard.residual`); then the sequential checks, sample by sample (`Health._judge`: the
detectors' debounce, the windows, the sensor checks, the outside warning). The live daemon
finishes one sample at a time, a batch of one row through the same code; replay finishes a few
hundred at once (the samples' inputs never depend on what the checks found).

Bit for bit whatever the batch: every numpy operation here is elementwise or within one row, and
the critic runs each row as its own one-row product (`CriticParams.reward_rows`); what was done
on Python floats before (the kinematics, the noise and lag terms) still is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .consistency import first_argmax
from .errors import SingularAttitudeError
from .kinematics import body_to_euler_rates
from .residual import QOI_NAMES, expected_sizes, qois_of_inputs
from .window import standardized_residuals

NO_INPUT, OUT_OF_BOX, JUDGED = "no input", "out of box", "judged"
"""What `evaluate` found where the detector judges: no input ``a`` (a commanded demand at the
singular pitch), ``a`` outside the box (nothing judged), or a statistic."""


@dataclass
class Step:
    """What `Health._step` found of one sample: the estimator's half and what the rest needs."""

    pending: object
    """The `PendingSample`."""
    euler_gyro: np.ndarray
    euler_kf: np.ndarray
    qois: np.ndarray
    judged: bool
    """The fault detector judges it (armed, in the box, not singular, in step)."""
    rate_variances: list | None
    """The filter's Euler-rate variances after this sample (standardized statistic only)."""
    events: list
    nis_pairs: list | None = None
    """The NIS check's ``(old, cur)`` windows (`GyroAttitudeCheck.advance`; None: not taken in or a first sample)."""


def evaluate(model, settings, critic_error, steps: list[Step], prev_q_a, window: bool):
    """``(margins, judged, prev_q_a)``: every step's envelope margin (an ``(n,)`` array); per step
    None, or ``(kind, statistic, axis, e)`` where the detector judges (``e`` the window check's
    residuals where it applies, else None); ``prev_q_a`` the QoIs of the latest judged input, which
    the next one's lag term starts from."""
    margins = model.envelope.f_hat(np.array([s.qois for s in steps]))  # eq. 3
    judged: list = [None] * len(steps)
    rows, a_rows, raw_rows = [], [], []
    for i, s in enumerate(steps):
        if not s.judged:
            continue
        p = s.pending
        angles = p.state.angles_rad.tolist()
        if p.commanded:
            try:
                rates = list(body_to_euler_rates(angles[0], angles[1], *p.demand_rad_s.tolist()))
                raw = list(body_to_euler_rates(angles[0], angles[1], *p.raw_demand_rad_s.tolist()))
            except SingularAttitudeError:
                judged[i] = (NO_INPUT, math.nan, None, None)
                continue
        else:
            rates = raw = s.euler_kf.tolist()
        rows.append(i)
        a_rows.append(angles + rates)
        raw_rows.append(angles + raw)
    if not rows:
        return margins, judged, prev_q_a
    a = np.array(a_rows, float)
    inside = [model.box.contains_row(row) for row in a_rows]
    keep, kept = [], []
    for k, (i, ok) in enumerate(zip(rows, inside)):
        if ok:
            keep.append(i)
            kept.append(k)
        else:
            judged[i] = (OUT_OF_BOX, math.nan, None, None)
    if not keep:
        return margins, judged, prev_q_a
    if len(kept) < len(rows):
        a = a[kept]
    rbar = model.critic_reward_rows(a).tolist()
    m = margins.tolist()
    err = [abs(-abs(m[i]) - r) for i, r in zip(keep, rbar)]  # eq. 16: |r_observed - rbar(a)|, on floats
    if settings.statistic != "standardized":
        for i, e in zip(keep, err):
            judged[i] = (JUDGED, e, None, None)
        return margins, judged, prev_q_a
    q = qois_of_inputs(np.array([a_rows[k] for k in kept] + [raw_rows[k] for k in kept], float)).tolist()
    q_as, q_raws = q[:len(keep)], q[len(keep):]
    tu, dqs = settings.tracking_uncertainty, []
    for i, q_a, q_raw in zip(keep, q_as, q_raws):
        p = steps[i].pending
        var = steps[i].rate_variances
        noise = (settings.gyro_noise_rad_s ** 2 + (var[0] + var[2] * math.sin(p.state.angles_rad[1]) ** 2
                                                   if not p.commanded else 0.0), var[0], var[1])
        lag = [0.0, 0.0, 0.0]  # the Kalman filter's Euler rates trail fast-changing ones by about kf_lag_s
        if prev_q_a is not None and p.dt_s:
            for j in (1, 2):
                lag[j] = settings.kf_lag_s * abs(q_a[j] - prev_q_a[j]) / p.dt_s
        prev_q_a = q_a
        dq = []
        for j in range(3):
            spread = tu * abs(q_raw[j] - q_a[j])
            v = noise[j] + spread * spread + lag[j] * lag[j]
            dq.append(math.sqrt(v) if v >= 0.0 else math.nan)
        dqs.append(dq)
    scales = [critic_error.scale(r) for r in rbar]
    expected, _ = expected_sizes(model.envelope, scales, np.array(q_as), np.array(dqs))
    for i, e, x, q_a, dq in zip(keep, err, expected.tolist(), q_as, dqs):
        p, qois = steps[i].pending, steps[i].qois
        axis = QOI_NAMES[first_argmax([_ratio(abs(float(qois[j]) - q_a[j]), dq[j]) for j in range(3)])]
        res = None
        if window and (p.flown_command or not p.commanded):
            # as the tracking check: not the sticks (RC_CHANNELS come at a few Hz, the vehicle moves
            # before the demand is seen) nor a fallback's attitude setpoint
            res = standardized_residuals(qois, q_a, dq, p.remembered_span_rad_s, p.state.angles_rad[1], tu)
        judged[i] = (JUDGED, e / x, axis, res)
    return margins, judged, prev_q_a


def _ratio(num: float, den: float) -> float:
    """``num / den`` as numpy divides (a zero divisor gives inf, or NaN for 0 / 0), for ``num >= 0``."""
    if den:
        return num / den
    return math.inf if num > 0 else math.nan
