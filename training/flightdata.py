"""Flight logs as training data: what the vehicle was asked to do, and what it measured doing it.

``flight_samples(path, box)`` reads a log through ``mavguard.flightlog.read_log`` and pairs each
ATTITUDE sample, while armed, with the offboard body-rate setpoint (SET_ATTITUDE_TARGET with the
attitude ignored and all three rates given) that had been held unchanged for at least
``settle_s``. That pair is one real run of the quadrotor problem:

- input ``a = [phi, theta, psi, phi_dot, theta_dot, psi_dot]``: the measured attitude and the
  *commanded* body rates as Euler rates at that attitude -- what the daemon checks for a setpoint;
- QoIs ``[p, phi_dot, theta_dot]``: the measured gyro rates through the kinematics at that attitude;
- noise ``sigma`` per QoI: the spread of the QoIs within the held setpoint, from the differences of
  consecutive samples (``std(diff) / sqrt 2``, blind to a slow trend), floored at ``min_sigma``.

A setpoint is taken only once the rate loop has settled on it (``settle_s``; sitl_mock's rate loop
lags by 0.05-0.1 s), so the QoIs are the vehicle's answer to the command and not the transient on
the way there. Samples are thinned to one per ``stride_s``; inputs outside the model's box are left
out (the SVM would extrapolate there). Pilot (RC) demands are not used: the stick-to-rate map of
a real vehicle is not in the log.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from mavguard.errors import ConfigError
from mavguard.flightlog import LogStats, log_format, read_log
from mavguard.kinematics import body_to_euler_rates

#: the quadrotor problem's shape, which the pairing above produces
QUADROTOR_INPUTS = ("phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot")
QUADROTOR_QOIS = ("p", "phi_dot", "theta_dot")
MASK_IGNORE_ATTITUDE = 128
MASK_IGNORE_RATES = 7
MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_SAFETY_ARMED = 128


@dataclass(frozen=True)
class FlightDataSettings:
    """How setpoints and measurements are paired."""

    settle_s: float = 0.3
    """a setpoint counts once it has been held this long (the rate loop has settled)"""
    fresh_s: float = 0.25
    """... and only while its latest copy is at most this old"""
    stride_s: float = 0.05
    """at most one sample per this much log time"""
    min_sigma: float = 1e-3
    """floor of a QoI's measured noise (rad/s)"""
    min_samples: int = 3
    """a held setpoint with fewer settled samples takes the log's median noise"""

    def __post_init__(self):
        for name in ("settle_s", "fresh_s", "stride_s", "min_sigma"):
            if not getattr(self, name) > 0:
                raise ConfigError(name, f"{getattr(self, name)!r} must be positive", "a number > 0")


@dataclass
class FlightSamples:
    """Real runs from flight logs: inputs (physical units), QoIs, each QoI's measured noise."""

    a: np.ndarray
    qois: np.ndarray
    sigma: np.ndarray
    t_s: np.ndarray
    log: np.ndarray
    """index into ``logs`` of each sample's log"""
    logs: list = field(default_factory=list)
    """one dict per log: path, samples, setpoints, what was left out and why"""

    def __len__(self) -> int:
        return len(self.a)


def check_quadrotor(model) -> None:
    """Refuse a model whose inputs or QoIs are not the quadrotor problem's (the pairing is its)."""
    if tuple(model.box.names) != QUADROTOR_INPUTS or tuple(model.envelope.qois) != QUADROTOR_QOIS:
        raise ConfigError("model", f"inputs {list(model.box.names)}, QoIs {list(model.envelope.qois)}: flight logs give "
                          "the quadrotor problem's", f"a model with inputs {list(QUADROTOR_INPUTS)} and QoIs {list(QUADROTOR_QOIS)}")


def flight_samples(paths, box, settings: FlightDataSettings = FlightDataSettings()) -> FlightSamples:
    """Real runs from every log in ``paths``, inside ``box``; ``LogError`` for a log that cannot be opened."""
    parts = [_one_log(str(p), box, settings) for p in paths]
    logs, cols = [], {k: [] for k in ("a", "qois", "sigma", "t_s", "log")}
    for i, (info, data) in enumerate(parts):
        logs.append(info)
        for k in ("a", "qois", "sigma", "t_s"):
            cols[k].append(data[k])
        cols["log"].append(np.full(len(data["t_s"]), i))
    cat = {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in cols.items()}
    dim, nq = len(box.names), len(QUADROTOR_QOIS)
    return FlightSamples(cat["a"].reshape(-1, dim), cat["qois"].reshape(-1, nq), cat["sigma"].reshape(-1, nq),
                         cat["t_s"], cat["log"].astype(int), logs)


def _one_log(path: str, box, s: FlightDataSettings):
    stats = LogStats(path, log_format(path))
    armed, sp, sp_t, held_t = False, None, -math.inf, -math.inf
    rows = []  # (t_s, segment, roll, pitch, yaw, p, q, r, cmd_p, cmd_q, cmd_r)
    setpoints = 0
    for t_s, msg in read_log(path, stats):
        kind = msg["mavpackettype"]
        if kind == "HEARTBEAT":
            if msg.get("autopilot") != MAV_AUTOPILOT_INVALID:  # the vehicle's, not a GCS's or mavguard's
                armed = bool(msg.get("base_mode", 0) & MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "SET_ATTITUDE_TARGET":
            mask = int(msg.get("type_mask", 0))
            cmd = (msg.get("body_roll_rate"), msg.get("body_pitch_rate"), msg.get("body_yaw_rate"))
            if not mask & MASK_IGNORE_ATTITUDE or mask & MASK_IGNORE_RATES or not all(map(math.isfinite, cmd)):
                sp = None  # an attitude setpoint, or some rate left to the autopilot: no rate command
                continue
            setpoints += 1
            if sp is None or max(abs(x - y) for x, y in zip(cmd, sp)) > 1e-6:
                held_t = t_s
            sp, sp_t = cmd, t_s
        elif kind == "ATTITUDE" and armed and sp is not None and t_s - sp_t <= s.fresh_s and t_s - held_t >= s.settle_s:
            vals = (msg["roll"], msg["pitch"], msg["yaw"], msg["rollspeed"], msg["pitchspeed"], msg["yawspeed"])
            if all(map(math.isfinite, vals)) and abs(math.cos(vals[1])) > 1e-3:
                rows.append((t_s, held_t, *vals, *sp))
    info = {"path": path, "log": os.path.basename(path), "messages": stats.messages, "bad_messages": stats.bad_messages,
            "rate_setpoints": setpoints, "settled_samples": len(rows), "unreadable": stats.unreadable}
    empty = {"a": np.zeros((0, len(box.names))), "qois": np.zeros((0, 3)), "sigma": np.zeros((0, 3)), "t_s": np.zeros(0)}
    if not rows:
        info.update(samples=0, outside_box=0)
        return info, empty
    m = np.asarray(rows, float)
    t, seg, roll, pitch, yaw = m[:, 0], m[:, 1], m[:, 2], m[:, 3], m[:, 4]
    euler_meas = body_to_euler_rates(roll, pitch, m[:, 5], m[:, 6], m[:, 7])
    euler_cmd = body_to_euler_rates(roll, pitch, m[:, 8], m[:, 9], m[:, 10])
    a = np.column_stack([roll, pitch, yaw, *euler_cmd])
    qois = np.column_stack([m[:, 5], euler_meas[0], euler_meas[1]])
    sigma = _segment_noise(seg, qois, s)
    keep = _thin(t, seg, s.stride_s)
    inside = box.contains(a)
    info.update(samples=int((keep & inside).sum()), outside_box=int((keep & ~inside).sum()),
                median_sigma=[round(float(v), 5) for v in np.median(sigma, axis=0)])
    k = keep & inside
    return info, {"a": a[k], "qois": qois[k], "sigma": sigma[k], "t_s": t[k]}


def _segment_noise(seg: np.ndarray, qois: np.ndarray, s: FlightDataSettings) -> np.ndarray:
    """Each sample's QoI noise: ``std(diff) / sqrt 2`` over its held setpoint's settled samples."""
    sigma = np.full(qois.shape, np.nan)
    for key in np.unique(seg):
        idx = np.flatnonzero(seg == key)
        if idx.size >= s.min_samples:
            sigma[idx] = np.std(np.diff(qois[idx], axis=0), axis=0) / math.sqrt(2.0)
    fill = np.nanmedian(sigma, axis=0) if np.isfinite(sigma).any() else np.full(qois.shape[1], s.min_sigma)
    sigma = np.where(np.isfinite(sigma), sigma, np.nan_to_num(fill, nan=s.min_sigma))
    return np.maximum(sigma, s.min_sigma)


def _thin(t: np.ndarray, seg: np.ndarray, stride_s: float) -> np.ndarray:
    """One sample per ``stride_s`` of log time, restarting at each held setpoint."""
    keep = np.zeros(t.size, bool)
    last, last_seg = -math.inf, None
    for i in range(t.size):
        if seg[i] != last_seg or t[i] - last >= stride_s - 1e-9:
            keep[i], last, last_seg = True, t[i], seg[i]
    return keep
