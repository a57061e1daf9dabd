"""The setpoint filter (paper Section V.A, Theorem 2, Algorithm 2): one `Decision` per offboard
SET_ATTITUDE_TARGET — forward (certified), replace (the selector's choice), fallback or drop.

A setpoint that cannot be checked (sender not allowed, model mismatch, a number that is not
finite, no or stale attitude, a state outside the trained box) is never forwarded: it gets the
fallback or is dropped (``FilterConfig.unchecked``). At the edge of the box a request that would
carry roll or pitch out of it within ``edge_horizon_s`` (a first-order rate loop from the measured
rates, `edge_bounds`) is bounded to the nearest one that keeps them inside (reason ``edge``), and
the selector searches within those bounds, so the vehicle is held in the box instead of bouncing
between a replacement and the fallback. `FilterConfig` is the filter's settings; the
selector's (`SelectorSettings`) are made from it with the critic error bounds the model file
gives (`filter_bounds`, the one place they are computed).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .alarms import Event, LogInfo, record_fields
from .config import FilterConfig
from .decode import Setpoint, fallback_fields, finite_number, replaced_fields
from .errors import SingularAttitudeError
from .kinematics import body_to_euler_rates, euler_rates_to_body
from .selector import Selector, SelectorSettings


@dataclass(slots=True)  # not frozen: a frozen __init__ costs ~1 us more, on the setpoint's path
class Decision:
    """What to do with one offboard setpoint. ``setpoint`` holds the fields to send for
    ``replace`` and ``fallback``; ``forward`` sends the original message unchanged. ``info``
    holds the log's fields; the filter's is a `FilterLog` (numbers as computed, rounded by `record`)."""

    action: str
    reason: str
    t_s: float
    setpoint: dict | None = None
    info: dict = field(default_factory=dict)

    def record(self) -> dict:
        out = {"event": "decision", "t_s": round(self.t_s, 6), "action": self.action, "reason": self.reason}
        out.update(record_fields(self.info))
        if self.setpoint is not None:
            out["sent"] = {k: self.setpoint[k] for k in ("body_roll_rate", "body_pitch_rate", "body_yaw_rate", "type_mask")}
        return out


@dataclass(slots=True)  # not frozen: a frozen __init__ costs ~1 us more, on the setpoint's path
class Command:
    """The body rates the filter last let through (forwarded, replaced, or zero for a fallback)."""

    body_rates_rad_s: np.ndarray
    t_s: float
    fallback: bool = False
    """A fallback's attitude setpoint: the vehicle's own controller chooses the rates."""


NO_COMMAND = Command(np.zeros(3), -math.inf)
RECENT_COMMANDS = 256
"""Commands kept for the tracking check: 0.2 s of a 10x flood at 125 Hz."""


def error_bound_of(stats: dict, rule: str = "auto", k: float = 4.0) -> float | None:
    """The critic error bound of Theorem 2 from a model file's error statistics, or ``None``.

    ``auto`` (the default): the file's ``certification`` bound when it has one -- the largest
    held-out overestimate of the distance to the boundary among the runs nearest it, where the
    certificate is decided (`training.certification`) -- else ``k_sigma``. Files written before
    that field keep exactly the ``k_sigma`` bound they always had.

    ``max`` is Theorem 2 literally: ``r_err_max``. But a maximum over finitely many runs is an
    extreme-value statistic: it measures the tail of one sample (the test fixture's critic has
    sigma_err 0.024 and r_err_max 0.26) and made the filter replace half of the truly safe
    requests. The paper's Section V.A closes with the remedy ``k_sigma``:
    ``mean_err + k * sigma_err`` (never more than ``r_err_max``). ``mean_weighted_err`` stands in
    for ``mean_err`` in files that lack it. Both are over the whole reward range, up to ten times
    the critic's error near the boundary on some problems (issue 11).
    """
    cert = stats.get("certification")
    if rule == "auto" and isinstance(cert, dict) and cert.get("bound") is not None:
        return float(cert["bound"])
    r_max = stats.get("r_err_max")
    if rule == "max":
        return None if r_max is None else float(r_max)
    mean = stats.get("mean_err", stats.get("mean_weighted_err"))
    sigma = stats.get("sigma_err")
    if mean is None or sigma is None:
        return None if r_max is None else float(r_max)
    bound = float(mean) + k * float(sigma)
    return bound if r_max is None else min(bound, float(r_max))


def strict_bound_of(stats: dict, rule: str = "auto") -> float | None:
    """The bound a replacement must clear (`SelectorSettings.candidate_bound`): Theorem 2's maximum
    error, near the boundary (``certification.max``) under ``auto`` when the file has it, else over
    the runs of the whole-range statistics (``r_err_max``)."""
    cert = stats.get("certification")
    if rule == "auto" and isinstance(cert, dict) and cert.get("max") is not None:
        return float(cert["max"])
    return error_bound_of(stats, "max")


def filter_bounds(model, settings: FilterConfig) -> tuple[float, float, list[str]]:
    """``(error_bound, candidate_bound, notes)``: the bound a request must clear to pass as it is
    (``filter.error_bound`` or the ``error_bound_rule``), and the one a replacement must clear
    (Theorem 2's own, never below the first: `SelectorSettings.candidate_bound` says why)."""
    notes = []
    bound = settings.error_bound
    if bound is None:
        bound = error_bound_of(model.error_stats, settings.error_bound_rule, settings.error_bound_k)
    if bound is None:
        bound = 0.0
        notes.append("the model has no critic error statistics and filter.error_bound is not set: Theorem 2 bound is 0")
    strict = settings.error_bound if settings.error_bound is not None else strict_bound_of(model.error_stats,
                                                                                            settings.error_bound_rule)
    bound = float(bound)
    return bound, (bound if strict is None else max(float(strict), bound)), notes


def selector_settings(settings: FilterConfig, error_bound: float, candidate_bound: float) -> SelectorSettings:
    """The selector's settings: the fields it shares with `FilterConfig` by name, and the bounds."""
    shared = {f.name for f in dataclasses.fields(SelectorSettings)} & {f.name for f in dataclasses.fields(FilterConfig)}
    shared -= {"error_bound"}  # the config's is an override; the selector's is the bound in force
    return SelectorSettings(**{name: getattr(settings, name) for name in shared},
                            error_bound=error_bound, candidate_bound=candidate_bound)


def certifiable_share(model, error_bound: float, n: int = 2000) -> float | None:
    """Share of uniform inputs in the trained box that the SVM calls valid and the critic vouches
    for (Theorem 2 at the point) and, where the model has one, the sign gate is sure of (or sure by
    its ``sure_k``, where the critic is not asked): how much the filter can let through unchanged."""
    if model.critic is None:
        return None
    a = model.box.uniform(n, np.random.default_rng(0))
    valid = model.decision_function(a) >= 0
    vouched = np.abs(model.critic_reward(a)) >= error_bound
    ok = valid & vouched
    ok[ok] = model.sure_valid(a[ok])  # the gate only where the rest holds: it is the costly part
    sure_k = None if model.gate is None else model.gate.sure_k
    if sure_k is not None:
        rest = valid & ~vouched
        ok[rest] = model.sure_valid(a[rest], sure_k)
    return float(ok.mean())


LOW_CERTIFIABLE = 0.05
"""Below this `certifiable_share`, `mavguard run` (at start) and `mavguard-train fit` say so."""


def certifiable_note(model, error_bound: float) -> tuple[float | None, str | None]:
    """`certifiable_share` and, below `LOW_CERTIFIABLE`, what it means for the flight."""
    share = certifiable_share(model, error_bound)
    if share is None or share >= LOW_CERTIFIABLE:
        return share, None
    source = model.error_stats.get("source", "training")
    return share, (f"the critic's error bound {error_bound:.3f} (from the model's {source} errors) leaves "
                   f"{share:.1%} of the trained box certifiable: most setpoints will be replaced "
                   f"or get the fallback; a model trained on more runs has a tighter bound")


def edge_bounds(angles_rad, euler_rates_rad_s, lo, hi, horizon_s: float, time_constant_s: float,
                margin_rad: float, rate_lo, rate_hi) -> tuple[list[float], list[float]]:
    """The Euler-rate commands ``(lo, hi)`` (roll, pitch, yaw) that keep roll and pitch within
    ``[lo + margin, hi - margin]`` after ``horizon_s``, for a rate loop that follows its command
    to first order with ``time_constant_s`` from the present rates ``euler_rates_rad_s`` (the
    attitude's kinematics held over the horizon), within ``[rate_lo, rate_hi]``. Yaw wraps and
    is not bounded. When no command in range keeps an angle inside, its bound is the rate
    limit that turns it back hardest.

    The angle moves ``c (H - g) + w g`` with ``g = tau (1 - exp(-H / tau))`` for command ``c``
    and present rate ``w``. Plain floats in and out (three numbers each: numpy's per-element
    cost is most of the work at this size); any sequences of numbers are accepted."""
    h, tau = float(horizon_s), float(time_constant_s)
    g = tau * (1.0 - math.exp(-h / tau)) if tau > 0.0 else 0.0
    gain = max(h - g, 1e-9)
    c_lo, c_hi = [float(v) for v in rate_lo], [float(v) for v in rate_hi]
    for i in (0, 1):
        low = (float(lo[i]) + margin_rad - float(angles_rad[i]) - float(euler_rates_rad_s[i]) * g) / gain
        high = (float(hi[i]) - margin_rad - float(angles_rad[i]) - float(euler_rates_rad_s[i]) * g) / gain
        c_lo[i], c_hi[i] = min(max(c_lo[i], low), float(rate_hi[i])), max(min(c_hi[i], high), float(rate_lo[i]))
    return c_lo, c_hi


def _rounded(value, digits):
    """``value`` rounded for the decision log, ``None`` if it is not a finite number."""
    if type(value) is float:  # the usual case, without `finite_number`'s conversion
        return round(value, digits) if math.isfinite(value) else None
    v = finite_number(value)
    return None if v is None else round(v, digits)


def _rounded_all(digits):
    return lambda values: [round(v, digits) for v in values]


LOG_FORMATS = {
    "request": lambda values: [_rounded(v, 5) for v in values],
    "edge": _rounded_all(5),
    "decision": lambda v: round(v, 5),
    "rbar": lambda v: None if math.isnan(v) else round(v, 5),
    "attitude": _rounded_all(4),
    "attitude_age_s": lambda v: round(v, 4),
    "change_rad_s": lambda v: round(v, 5),
}
"""How the decision log rounds the filter's numbers (`FilterLog`: when the record is made)."""


class FilterLog(LogInfo):
    """A decision's log fields, rounded by `LOG_FORMATS` when the record is made."""

    __slots__ = ()
    formats = LOG_FORMATS


def _allowed(patterns: list[str], sender: tuple[int, int]) -> bool:
    if not patterns:
        return True
    for pat in patterns:
        s, _, c = pat.partition(":")
        if (s == "*" or s == str(sender[0])) and (c in ("*", "") or c == str(sender[1])):
            return True
    return False


class SetpointFilter:
    """``decide(setpoint, state, mismatch)`` → a `Decision` and maybe an `Event`; counts into ``counters``.

    ``state`` is the Monitor's latest `VehicleState` (None without a usable ATTITUDE)."""

    def __init__(self, model, settings: FilterConfig, counters: dict):
        self.settings = settings
        self.counters = counters
        self.error_bound, self.candidate_bound, self.notes = filter_bounds(model, settings)
        self.selector = Selector(model, selector_settings(settings, self.error_bound, self.candidate_bound))
        if model.critic is None:
            self.notes.append("the model has no critic: setpoints are checked by the SVM alone; fault detection is off")
        self.certifiable_share, note = certifiable_note(model, self.error_bound)
        if note:
            self.notes.append(note)
        self.rng = np.random.default_rng(settings.seed)
        box, kernel = model.box, self.selector.kernel
        self._box_lo, self._box_hi = box.lo.tolist(), box.hi.tolist()  # floats for the edge look-ahead
        self._rate_lo, self._rate_hi = kernel.lo_c.tolist(), kernel.hi_c.tolist()
        self.recent_commands: deque[Command] = deque([NO_COMMAND], maxlen=RECENT_COMMANDS)
        """What was let through lately, oldest first: several setpoints can arrive between two
        ATTITUDE samples, and the tracking check must know every one the vehicle may have flown."""
        self._last_setpoint_t_s: dict = {}
        """Each sender's previous setpoint time: the setpoint period of the edge look-ahead."""
        self.last_thrust: float | None = None
        """Thrust of the latest setpoint let through, for a fallback whose request has none."""

    def decide(self, sp: Setpoint, state, mismatch: str | None) -> list:
        s, t_s = self.settings, sp.t_s
        self.counters["setpoints"] += 1
        info = FilterLog(sender=f"{sp.sender[0]}:{sp.sender[1]}", request=sp.requested_rad_s)
        if not _allowed(s.allow_senders, sp.sender):
            return self._unchecked("sender", sp, state, info)
        if mismatch is not None:
            return self._unchecked("mismatch", sp, state, info)
        if not sp.finite:
            return self._unchecked("nonfinite", sp, state, info)
        if sp.attitude_only:
            self.counters["attitude_setpoints"] += 1
            if s.attitude_setpoints == "block":
                self.counters["dropped"] += 1
                return [Decision("drop", "attitude_blocked", t_s, None, info),
                        Event("blocked", "MG attitude setpoint blocked", t_s, info)]
            self.counters["forwarded"] += 1
            return [Decision("forward", "attitude_only", t_s, None, info)]
        if state is None:
            return self._unchecked("no_attitude", sp, state, info)
        if t_s - state.t_s > s.max_attitude_age_s:
            info["attitude_age_s"] = t_s - state.t_s
            return self._unchecked("stale", sp, state, info)
        if not state.in_box:
            return self._unchecked("outside_box", sp, state, info)
        rates = sp.body_rates_rad_s
        angles = state.angles_rad.tolist()
        phi, theta = angles[0], angles[1]
        try:
            euler = body_to_euler_rates(phi, theta, *rates)
        except SingularAttitudeError:
            return self._unchecked("outside_box", sp, state, info)
        bounds = self._edge(sp, state, phi, theta)
        held = None
        if bounds is not None:  # np.clip's minimum(maximum(x, lo), hi), on three floats
            clipped = [min(max(v, lo), hi) for v, lo, hi in zip(euler, *bounds)]
            if not all(c == v for c, v in zip(clipped, euler)):  # the request would leave the box:
                held = clipped  # the one nearest it that stays inside
                info["edge"] = held
        a = np.array([*angles, *(euler if held is None else held)])
        check = self.selector.check(a)
        info.update(decision=check.decision, rbar=check.rbar, attitude=angles, attitude_age_s=t_s - state.t_s)
        if check.certified and held is None:
            return self._accept(rates, sp, info)
        if check.certified:
            sel_a, kind = a, "edge"
        else:
            sel = self.selector.select(a, self.rng, bounds)
            info["selector"] = sel.kind
            if sel.a is None:
                return self._fallback("no_safe_candidate", sp, state, info, alarm="fallback")
            if sel.kind == "request" and held is None:
                return self._accept(rates, sp, info)
            sel_a, kind = sel.a, ("edge" if sel.kind == "request" else sel.kind)
        return self._replace(sel_a, kind, rates, phi, theta, sp, info)

    def _edge(self, sp: Setpoint, state, phi: float, theta: float):
        """The edge look-ahead's Euler-rate bounds at ``state`` (`edge_bounds`), or ``None`` when off."""
        s = self.settings
        previous, self._last_setpoint_t_s[sp.sender] = self._last_setpoint_t_s.get(sp.sender), sp.t_s
        if not s.edge_guard:
            return None
        horizon_s = s.edge_horizon_s
        if horizon_s is None:
            horizon_s = 0.02 if previous is None else min(max(sp.t_s - previous, 0.005), 0.5)
        try:
            now = body_to_euler_rates(phi, theta, *state.body_rates_rad_s.tolist())
        except SingularAttitudeError:
            return None
        if not (math.isfinite(now[0]) and math.isfinite(now[1]) and math.isfinite(now[2])):
            return None
        return edge_bounds(state.angles_rad.tolist(), now, self._box_lo, self._box_hi, horizon_s, s.edge_time_constant_s,
                           s.edge_margin_rad, self._rate_lo, self._rate_hi)

    def _replace(self, sel_a, kind, rates, phi, theta, sp: Setpoint, info):
        t_s = sp.t_s
        new_rates = [float(v) for v in euler_rates_to_body(phi, theta, *sel_a[3:].tolist())]
        info["change_rad_s"] = math.dist(new_rates, rates)
        self.counters["replaced"] += 1
        self._remember(new_rates, sp)
        text = f"MG setpoint replaced {rates[0]:.1f},{rates[1]:.1f},{rates[2]:.1f}"
        return [Decision("replace", kind, t_s, replaced_fields(sp, new_rates), info), Event("replaced", text, t_s, info)]

    def _accept(self, rates, sp: Setpoint, info):
        self.counters["forwarded"] += 1
        self._remember(rates, sp)
        info["change_rad_s"] = 0.0
        return [Decision("forward", "certified", sp.t_s, None, info)]

    def _remember(self, rates, sp: Setpoint):
        self._let_through(Command(np.asarray(rates, float), sp.t_s))
        thrust = sp.thrust
        if thrust is not None:
            self.last_thrust = thrust

    def _unchecked(self, reason, sp: Setpoint, state, info):
        self.counters["unchecked"] += 1
        if self.settings.unchecked == "drop":
            self.counters["dropped"] += 1
            return [Decision("drop", reason, sp.t_s, None, info), Event("unchecked", f"MG setpoint {reason}: dropped", sp.t_s, info)]
        policy = "level" if self.settings.fallback == "drop" else self.settings.fallback
        return self._fallback(reason, sp, state, info, alarm="unchecked", policy=policy)

    @property
    def command(self) -> Command:
        """The latest `Command` let through."""
        return self.recent_commands[-1]

    def _let_through(self, command: Command) -> None:
        self.recent_commands.append(command)

    def _fallback(self, reason, sp: Setpoint, state, info, alarm, policy=None):
        policy = policy or self.settings.fallback
        t_s = sp.t_s
        if policy == "drop":
            self.counters["dropped"] += 1
            return [Decision("drop", reason, t_s, None, info), Event(alarm, f"MG setpoint {reason}: dropped", t_s, info)]
        out = self.fallback_setpoint(sp.fields, policy, state)
        self.counters["fallback"] += 1
        self._let_through(Command(np.zeros(3), t_s, fallback=True))
        return [Decision("fallback", reason, t_s, out, info), Event(alarm, f"MG setpoint {reason}: fallback", t_s, info)]

    def fallback_setpoint(self, fields: dict, policy: str, state=None) -> dict:
        """Zero body rates under the request's target ids; ``level`` also asks for a level attitude
        at ``state``'s heading (north without one), ``hold`` ignores the attitude. Thrust is the
        request's if finite, else the last one let through, else ``fallback_thrust``."""
        thrust = finite_number(fields.get("thrust"))
        if thrust is None:
            thrust = self.last_thrust if self.last_thrust is not None else self.settings.fallback_thrust
        yaw_rad = float(state.angles_rad[2]) if state is not None else 0.0
        return fallback_fields(fields, policy == "level", yaw_rad, thrust)
