"""Replay: the daemon's Monitor over a flight log, on the log's clock, and what it found.

``replay_log(path, model)`` feeds every message of ``flightlog.read_log`` to one ``Monitor`` (the
code ``mavguard run`` uses; only the clock differs) and returns a ``Replay``: the Monitor's
decisions and alarms with their log times, its evaluated ATTITUDE samples, the armed intervals,
and the timeline of body-rate samples. The Monitor's health checks finish the ATTITUDE samples
``ReplaySettings.batch`` at a time (`Monitor.finish_batch`, `mavguard.health_rows`): the same
decisions, alarms and values, bit for bit, as finishing each at once. The timeline is evaluated
afterwards in one batch: the measured body rates (IMU at its own rate in a DataFlash log, with the
ATT angles interpolated to it; ATTITUDE's rates in a .tlog) through the kinematics give the QoIs
``[p, phi_dot, theta_dot]`` and the envelope's margin, and the model's SVM gives its decision
where the input is in the box.
Intervals outside (margin < 0) and near (0 <= margin < ``near_margin``) the envelope come from
that timeline; each outside interval says which alarm flagged it, or why none did.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from statistics import median

import numpy as np

from .config import DaemonConfig
from .flightlog import LogStats, log_format, read_log
from .health import OUTSIDE_SAMPLES
from .kinematics import body_to_euler_rates, wrap_pi
from .monitor import Alarm, Decision, Monitor, MonitorSettings

#: alarm kinds that flag an excursion from the envelope (measured, demanded or a fault)
FLAG_KINDS = ("outside", "envelope", "fault", "sensor")
#: `Replay.samples`' columns: the Monitor's evaluated ATTITUDE samples
ATTITUDE_COLUMNS = ("t_s", "boot_s", "roll", "pitch", "yaw", "p", "q", "r", "margin", "fault_err", "fault_cutoff", "armed",
                    "in_box")
_FINISHED = slice(ATTITUDE_COLUMNS.index("margin"), ATTITUDE_COLUMNS.index("fault_cutoff") + 1)
"""The columns a sample's batch fills in when it is finished: margin, fault_err, fault_cutoff."""


def make_monitor(model, config: DaemonConfig | None = None) -> Monitor:
    """The Monitor replay drives, built as ``mavguard run`` builds it."""
    return Monitor(model, MonitorSettings.of(config or DaemonConfig()))


@dataclass
class ReplaySettings:
    """What replay calls near, how it groups samples, and how slow a stream may be."""

    near_margin: float = 0.1
    """a sample with envelope margin in [0, near_margin) is near the envelope"""
    merge_gap_s: float = 0.1
    """samples of one kind closer than this form one interval"""
    min_rate_hz: float = 5.0
    """an attitude stream slower than this is too low to judge short excursions"""
    flag_window_s: float = 1.0
    """an alarm up to this long before or after an outside interval flags it"""
    tick_s: float = 0.1
    """how often, in log time, the Monitor's time-driven checks run"""
    stale_factor: float = 2.5
    """replay's staleness policy: the attitude is stale after this many times the median interval
    of the latest attitude samples, when that is longer than the daemon's ``max_attitude_age_s``
    (a log recorded at 1 Hz is not a link that went stale every second)"""
    stale_window: int = 25
    """attitude intervals the median is taken over"""
    batch: int = 512
    """ATTITUDE samples the health checks finish together (`Monitor.finish_batch`); 1: each at once,
    as the daemon does. The same decisions and alarms either way"""
    prepare_selector: str = "auto"
    """``auto``: skip the selector's per-sample state half in a DataFlash log, which holds no
    setpoint (the pilot-demand check then computes it when it needs it); ``always``: as the daemon"""


@dataclass
class Replay:
    """A replayed log: the Monitor's outputs, the timeline and the intervals."""

    path: str
    stats: LogStats
    events: list = field(default_factory=list)
    samples: dict = field(default_factory=dict)
    timeline: dict = field(default_factory=dict)
    armed: list = field(default_factory=list)
    intervals: list = field(default_factory=list)
    counters: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    attitude_rate_hz: float = math.nan
    slow_spans: list = field(default_factory=list)
    limits: dict = field(default_factory=dict)
    staleness: dict = field(default_factory=dict)

    @property
    def alarms(self) -> list:
        return [e for e in self.events if isinstance(e, Alarm)]

    @property
    def decisions(self) -> list:
        return [e for e in self.events if isinstance(e, Decision)]


def replay_log(path, model, config: DaemonConfig | None = None, settings: ReplaySettings = ReplaySettings()) -> Replay:
    """Replay ``path`` through a Monitor of ``model``; what could not be read is in ``stats``."""
    stats = LogStats(str(path), log_format(path))
    monitor = make_monitor(model, config)
    out = Replay(str(path), stats, notes=list(monitor.notes))
    # a DataFlash log holds no offboard setpoint (flightlog makes none of it): the selector's
    # per-sample state half, which only setpoints use, is left out
    monitor.prepare_selector = settings.prepare_selector == "always" or stats.format != "dataflash"
    att_t, att_rows, gyro_rows = [], [], []  # a row a sample, made columns at the end
    armed_since, last_tick, t_s = None, -math.inf, 0.0
    events = out.events
    monitor.batch, slots = [], []  # slots: per queued sample, where its alarms go in events and its row
    max_age_s = monitor.settings.filter.max_attitude_age_s
    daemon_stale, shadow_stale = 0, False  # what the daemon's own age rule would have raised
    for t_s, msg in read_log(path, stats):
        kind = msg["mavpackettype"]
        if kind == "BODY_RATES":
            gyro_rows.append((t_s, msg["boot_s"], msg["p_rad_s"], msg["q_rad_s"], msg["r_rad_s"]))
            continue
        events += monitor.on_message(msg, t_s, "offboard" if kind == "SET_ATTITUDE_TARGET" else "vehicle")
        if len(monitor.batch) > len(slots):  # an ATTITUDE sample: its alarms come right after its message's
            slots.append((len(events), len(att_t)))
        if t_s - last_tick >= settings.tick_s:
            last_tick = t_s
            events += monitor.tick(t_s)
            st = monitor.state
            if monitor.armed and st is not None and not shadow_stale and t_s - st.t_s > max_age_s:
                shadow_stale, daemon_stale = True, daemon_stale + 1
        if kind == "ATTITUDE":
            s = monitor.state
            if s is not None and s.t_s == t_s:
                att_t.append(t_s)  # margin and the detector's: NaN until its batch is finished
                att_rows.append([t_s, s.vehicle_t_s, *s.angles_rad.tolist(), *s.body_rates_rad_s.tolist(), s.margin,
                                 s.fault_err, s.fault_cutoff, s.armed, s.in_box])
                shadow_stale = False
                n = len(att_t)
                if n >= 4 and (n <= settings.stale_window or n % 10 == 0):
                    recent = att_t[-settings.stale_window - 1:]
                    policy_s = settings.stale_factor * median(b - a for a, b in zip(recent, recent[1:]))
                    monitor.stale_after_s = policy_s if policy_s > max_age_s else None
        elif kind == "HEARTBEAT":
            if monitor.armed and armed_since is None:
                armed_since = t_s
            elif not monitor.armed and armed_since is not None:
                out.armed.append([armed_since, t_s])
                armed_since = None
        if len(slots) >= settings.batch:
            _finish_batch(monitor, events, slots, att_t, att_rows)
    _finish_batch(monitor, events, slots, att_t, att_rows)
    monitor.batch = None
    events += monitor.flush()
    if armed_since is not None:
        out.armed.append([armed_since, t_s])
        out.notes.append(f"the log ends at {t_s:.2f} s while armed (no disarm)")
    if stats.unreadable:
        out.notes.append(stats.unreadable)
    out.counters = dict(monitor.counters)
    out.samples = _columns(att_rows, ATTITUDE_COLUMNS)
    out.limits = {f"{lim.qoi}_{lim.kind}": lim.value for lim in model.envelope.limits}
    _rates(out, settings)
    _staleness(out, monitor, max_age_s, daemon_stale, settings)
    out.timeline = _timeline(out.samples, _columns(gyro_rows, ("t_s", "boot_s", "p", "q", "r")), model, out.armed)
    out.intervals = _intervals(out, settings)
    return out


def _columns(rows: list, names: tuple) -> dict:
    """Rows of floats as one float array per name."""
    cols = np.array(rows, float).reshape(-1, len(names)).T.copy()
    return dict(zip(names, cols))


def _finish_batch(monitor: Monitor, events: list, slots: list, att_t: list, att_rows: list) -> None:
    """The queued samples finished (`Monitor.finish_batch`): each one's alarms into ``events`` where
    finishing it at once would have put them, its margin and detector statistic into its row."""
    if not slots:
        return
    done = monitor.finish_batch()
    assert len(done) == len(slots)
    start = slots[0][0]
    merged, last = events[start:start], start
    for (at, row), (state, alarms) in zip(slots, done):
        if row < len(att_t) and att_t[row] == state.t_s:
            att_rows[row][_FINISHED] = state.margin, state.fault_err, state.fault_cutoff
        merged += events[last:at]
        merged += alarms
        last = at
    events[start:] = merged + events[last:]
    slots.clear()


def _rates(out: Replay, settings: ReplaySettings) -> None:
    """The attitude stream's median rate and the spans where it was slower than ``min_rate_hz``."""
    t = out.samples["t_s"]
    if t.size < 2:
        out.notes.append("fewer than two attitude samples: nothing to judge")
        return
    dt = np.diff(t)
    positive = dt[dt > 0]
    out.attitude_rate_hz = float(1.0 / np.median(positive)) if positive.size else math.nan
    slow = dt > 1.0 / settings.min_rate_hz
    spans = []
    for i in np.flatnonzero(slow):
        if spans and abs(spans[-1][1] - t[i]) < 1e-9:
            spans[-1][1] = float(t[i + 1])
        else:
            spans.append([float(t[i]), float(t[i + 1])])
    out.slow_spans = spans
    if out.attitude_rate_hz < settings.min_rate_hz:
        out.notes.append(f"attitude at {out.attitude_rate_hz:.1f} Hz, below {settings.min_rate_hz:g} Hz: "
                         "too low to judge short excursions")


def _staleness(out: Replay, monitor: Monitor, max_age_s: float, daemon_stale: int, settings: ReplaySettings) -> None:
    """Replay's staleness policy as the report states it, and whether the log's attitude rate lets
    a setpoint be judged: the daemon checks a setpoint only against attitude younger than
    ``max_age_s``, so a log whose intervals pass that age (more than 5 % of them while armed) is too
    slow to say what the daemon would have done with a setpoint."""
    t, armed = out.samples["t_s"], out.samples["armed"].astype(bool)
    dt = np.diff(t)
    long_gaps = (dt > max_age_s) & armed[:-1] if dt.size else np.zeros(0, bool)
    armed_gaps = int(armed[:-1].sum()) if dt.size else 0
    share = float(long_gaps.sum() / armed_gaps) if armed_gaps else 0.0
    med = float(np.median(dt[dt > 0])) if (dt > 0).any() else math.nan
    replay_age = monitor.stale_after_s or max_age_s
    out.staleness = {"daemon_max_age_s": max_age_s, "replay_stale_after_s": round(replay_age, 4),
                     "median_interval_s": None if not math.isfinite(med) else round(med, 4),
                     "armed_gaps_beyond_daemon_age": int(long_gaps.sum()), "armed_gap_share": round(share, 4),
                     "daemon_stale_alarms": daemon_stale,
                     "setpoints_judgeable": share <= 0.05}
    if share > 0.05:
        out.notes.append(
            f"attitude at {out.attitude_rate_hz:.1f} Hz: {100 * share:.0f} % of its armed intervals are longer than the "
            f"{max_age_s:g} s the daemon allows a setpoint's attitude, so the rate is too low to judge the setpoints "
            f"(the daemon's own rule would have raised {daemon_stale} 'attitude stale' alarms); replay calls it "
            f"stale only after {settings.stale_factor:g} x the median interval ({replay_age:.2f} s)")


def _euler(roll, pitch, p, q, r) -> tuple:
    """Euler rates where defined; NaN within the kinematics' margin of pitch ±90°."""
    ok = np.abs(np.cos(pitch)) > 1e-3
    rates = body_to_euler_rates(np.where(ok, roll, 0.0), np.where(ok, pitch, 0.0), p, q, r)
    return tuple(np.where(ok, v, np.nan) for v in rates)


def _timeline(att: dict, gyro: dict, model, armed: list) -> dict:
    """Body-rate samples with angles, QoIs, envelope margin and SVM decision, in one batch."""
    if gyro["t_s"].size and att["t_s"].size:
        t = gyro["t_s"]
        tl = {"t_s": t, "boot_s": gyro["boot_s"], "p": gyro["p"], "q": gyro["q"], "r": gyro["r"]}
        # ATT angles at the IMU's times: roll and yaw unwrapped across ±pi first, so that a
        # roll through 180° interpolates through 180° and not through 0
        tl["pitch"] = np.interp(t, att["t_s"], att["pitch"])
        for k in ("roll", "yaw"):
            tl[k] = wrap_pi(np.interp(t, att["t_s"], np.unwrap(att[k])))
    else:
        tl = {k: att[k] for k in ("t_s", "boot_s", "roll", "pitch", "yaw", "p", "q", "r")}
    t = tl["t_s"]
    phi_dot, theta_dot, psi_dot = _euler(tl["roll"], tl["pitch"], tl["p"], tl["q"], tl["r"])
    tl.update(phi_dot=phi_dot, theta_dot=theta_dot, psi_dot=psi_dot)
    qois = np.column_stack([tl["p"], phi_dot, theta_dot])
    finite = np.all(np.isfinite(qois), axis=1)
    margin = np.full(t.size, np.nan)
    if finite.any():
        margin[finite] = model.envelope.f_hat(qois[finite])
    tl["margin"] = margin
    tl["armed"] = np.zeros(t.size, bool)
    for start, end in armed:
        tl["armed"] |= (t >= start) & (t <= end)
    # the Monitor's own margin and detector statistic, held from its latest sample
    idx = np.searchsorted(att["t_s"], t, side="right") - 1 if att["t_s"].size else np.full(t.size, -1)
    att = dict(att, svm_decision=_svm(att, model))
    for k in ("margin", "fault_err", "fault_cutoff", "svm_decision"):
        col = np.full(t.size, np.nan)
        if att["t_s"].size:
            col[idx >= 0] = att[k][idx[idx >= 0]]
        tl[f"monitor_{k}"] = col
    return tl


def _svm(att: dict, model) -> np.ndarray:
    """The SVM's decision at the Monitor's samples (angles, gyro Euler rates), in one batch; NaN
    outside the box. At the attitude rate, not the IMU's: the SVM's cost grows with its support."""
    roll, pitch = att["roll"], att["pitch"]
    a = np.column_stack([roll, pitch, att["yaw"], *_euler(roll, pitch, att["p"], att["q"], att["r"])])
    inside = np.all(np.isfinite(a), axis=1)
    inside[inside] = model.box.contains(a[inside])
    svm = np.full(len(a), np.nan)
    if inside.any():
        svm[inside] = model.decision_function(a[inside])
    return svm


def _runs(t: np.ndarray, mask: np.ndarray, gap_s: float) -> list[tuple[int, int]]:
    """Index ranges ``[i, j]`` of ``mask``'s samples, joining those closer than ``gap_s``."""
    runs = []
    for i in np.flatnonzero(mask):
        if runs and t[i] - t[runs[-1][1]] <= gap_s:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return [(i, j) for i, j in runs]


def _intervals(out: Replay, settings: ReplaySettings) -> list[dict]:
    tl, att = out.timeline, out.samples
    t, margin = tl["t_s"], tl["margin"]
    found = []
    with np.errstate(invalid="ignore"):
        outside = margin < 0.0
        near = (margin >= 0.0) & (margin < settings.near_margin)
    for kind, mask in (("outside", outside), ("near", near & ~_widen(t, outside, settings.merge_gap_s))):
        for i, j in _runs(t, mask, settings.merge_gap_s):
            sl = slice(i, j + 1)
            k = i + int(np.nanargmin(margin[sl]))
            rec = {"start_s": round(float(t[i]), 4), "end_s": round(float(t[j]), 4), "kind": kind,
                   "samples": int(mask[sl].sum()), "min_margin": round(float(margin[k]), 4),
                   "peak_s": round(float(t[k]), 4),
                   "qois_at_peak": [_round(tl[c][k]) for c in ("p", "phi_dot", "theta_dot")],
                   "armed": bool(tl["armed"][sl].any()), "boot_s": round(float(tl["boot_s"][i]), 4),
                   "unix_s": _round(out.stats.unix_s(float(t[i])))}
            if kind == "outside":
                rec.update(_judged(out, rec, float(t[i]), float(t[j]), att, settings))
            found.append(rec)
    found.sort(key=lambda r: (r["start_s"], r["kind"]))
    return found


def _widen(t, mask, gap_s):
    """``mask`` grown by ``gap_s`` either side (a near sample beside an outside one is part of it)."""
    if not mask.any():
        return mask
    ts = t[mask]
    idx = np.searchsorted(ts, t)
    before = np.abs(t - ts[np.clip(idx - 1, 0, ts.size - 1)])
    after = np.abs(ts[np.clip(idx, 0, ts.size - 1)] - t)
    return np.minimum(before, after) <= gap_s


def _judged(out: Replay, rec: dict, start_s: float, end_s: float, att: dict, settings: ReplaySettings) -> dict:
    """Which alarm flagged an outside interval, or why none did."""
    lo, hi = start_s - settings.flag_window_s, end_s + settings.flag_window_s
    flags = [a for a in out.alarms if a.kind in FLAG_KINDS and lo <= a.t_s <= hi]
    inside = (att["t_s"] >= start_s) & (att["t_s"] <= end_s) if att["t_s"].size else np.zeros(0, bool)
    seen = int(inside.sum())
    run = best = 0
    for m in att["margin"][inside] if seen else []:
        run = run + 1 if m < 0 else 0
        best = max(best, run)
    info = {"monitor_samples": seen, "monitor_outside_in_a_row": best}
    earlier = [a for a in out.alarms if a.kind == "outside" and a.t_s < lo]
    if not flags and best >= OUTSIDE_SAMPLES and earlier:
        flags = earlier[-1:]
        info["note"] = (f"the monitor's outside warning at {flags[0].t_s:.2f} s had not cleared "
                        "(its margin must rise above 0.05 first)")
    if flags:
        first = flags[0]
        info.update(flagged=True, alarm={"t_s": round(first.t_s, 4), "kind": first.kind, "sent": first.send},
                    delay_s=round(first.t_s - start_s, 4))
        return info
    if not rec["armed"]:
        why = "disarmed: the monitor alarms only while armed"
    elif any(s <= start_s <= e for s, e in out.slow_spans) or best == 0:
        why = (f"attitude rate too low to judge: {rec['samples']} body-rate samples ({end_s - start_s:.2f} s) outside; "
               f"of the monitor's attitude samples ({out.attitude_rate_hz:.1f} Hz) {seen} fall in it, none outside")
    else:
        why = (f"debounce: the monitor saw {best} of its attitude samples outside in a row; "
               f"its warning needs {OUTSIDE_SAMPLES}")
    info.update(flagged=False, why=why)
    return info


def _round(v, digits=4):
    """``v`` rounded, ``None`` for no value or a non-finite one (JSON has no NaN)."""
    return None if v is None or not math.isfinite(float(v)) else round(float(v), digits)
