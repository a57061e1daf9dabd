"""The setpoint selector: is a requested input safe, and if not, which safe input is closest?

Paper Section V.A: the SVM says which side of the boundary an input is on, the critic ``rbar``
estimates how far (``|rbar| ~ |f_hat|``, eq. 11), and Theorem 2 trusts the side only where the
critic's distance clears its maximum error ``r_err_max``. We certify an input ``a`` when

1. it lies in the box the model was trained on (outside it the SVM extrapolates),
2. the SVM calls it valid, at the measured state and at the state moved by ``+-sigma_state``
   along each measured axis (ours: the state is a few ms old by the time the setpoint flies), and
3. ``|rbar| >= error_bound`` at ``a`` *and along the segment from the anchor to ``a``* in the
   controllable dimensions (``path_points`` points). The anchor is the fallback input (zero
   rates), valid by construction. ``f_hat`` is continuous, so if the critic's distance never
   drops below its error bound on the way from a valid point to ``a``, the truth cannot have
   crossed the boundary there: this catches an SVM that is wrong far from the boundary, which
   Theorem 2 at the single point ``a`` cannot. ``path_points = 0`` is Theorem 2 at ``a`` alone.

``minimax`` mode (DESIGN.md): the candidates are the request, ``line_candidates`` points on the
segment from the request to the anchor, and ``D`` perturbations ``request + N(0, sigma_alpha)`` of
the controllable dimensions. Each is scored by its worst SVM decision over ``M`` perturbations
``N(0, sigma_state)`` of the measured (non-controllable) dimensions plus the unperturbed state.
Among certified candidates whose worst case is valid the closest to the request wins; else the
certified one with the best worst case; else nothing (the caller sends its fallback).

``paper`` mode is Algorithm 2 literally: among the ``D`` perturbations the SVM calls valid, the
one of largest ``|rbar|`` if it beats the request's (eq. 15), returned only if the SVM calls it
valid.

Speed: the RBF kernel factorizes over the split into state and control dimensions,
``k(x, sv) = k_s(x_s, sv_s) k_c(x_c, sv_c)``, so the ``n_candidates x (M + 1)`` decisions cost
``(n_candidates + M + 1) x n_sv`` exponentials. Pure numpy; randomness comes in as a Generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MODES = ("minimax", "paper")
_F32_GUARD = 1e-5  # float32 critic: bound on its rounding error (observed < 1e-6), in reward units
_CHUNK = 4  # first batch of perturbed candidates path-checked at once (then 8, 16, ...)


@dataclass(frozen=True)
class SelectorSettings:
    """What the selector searches over and how strict it is (see the module docstring)."""

    mode: str = "minimax"
    candidates: int = 64
    """D: random perturbations of the request's controllable dimensions."""
    line_candidates: int = 8
    """Points on the segment from the request to the anchor (minimax mode only)."""
    sigma_alpha: float = 0.1
    """Spread of the candidate perturbations, physical units of the controllable dimensions."""
    state_perturbations: int = 6
    """M: perturbations of the measured dimensions per candidate for the worst case."""
    sigma_state: float = 0.02
    """Spread of the state perturbations, physical units of the measured dimensions."""
    path_points: int = 8
    """Critic checks on the segment anchor → input; 0 checks the input alone (Theorem 2). The
    spacing must stay below ``2 * error_bound / L`` for a margin that changes at rate ``L``
    along the segment (quadrotor: ``L <= 2.3`` per unit of the segment)."""
    error_bound: float = 0.0
    """The critic's error bound of Theorem 2 for a request checked as it is, in reward units."""
    candidate_bound: float | None = None
    """The bound a replacement the selector picks must clear (``None``: ``error_bound``). It may
    be stricter: the closest certified candidate is chosen *because* it sits at the edge of the
    certified set, where the critic most overstates the distance (a winner's curse), while a
    request arrives without that selection."""
    max_path_checks: int = 16
    """Perturbed candidates whose own path is walked per decision, at most (bounds the worst case;
    the request and the line candidates need none of their own, see `_PathMinima`)."""

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r} is not one of {MODES}")
        for name in ("candidates", "line_candidates", "state_perturbations", "path_points", "max_path_checks"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        if self.candidate_bound is not None and not (self.candidate_bound >= 0.0):
            raise ValueError("candidate_bound must be >= 0")
        for name in ("sigma_alpha", "sigma_state", "error_bound"):
            if not (getattr(self, name) >= 0.0):
                raise ValueError(f"{name} must be >= 0")


@dataclass(frozen=True)
class Check:
    """How one input fares: the fast path of the filter."""

    in_box: bool
    decision: float
    """SVM decision value (>= 0 is valid)."""
    rbar: float
    """Critic estimate at the input (NaN without a critic)."""
    path_min: float
    """Smallest ``|rbar|`` on the segment anchor → input (inf without a critic)."""
    certified: bool


@dataclass(frozen=True)
class Selection:
    """The selector's answer. ``a`` is ``None`` when no candidate could be certified."""

    a: np.ndarray | None
    kind: str
    """``request``, ``closest``, ``best_worst_case``, ``paper`` or ``none``."""
    distance: float
    """Euclidean distance from the request in the controllable dimensions (physical units)."""
    worst_case: float
    """Worst SVM decision over the state perturbations (minimax) or the SVM decision (paper)."""
    rbar: float
    evaluated: int
    """Candidates scored."""


class Selector:
    """Certifies inputs and picks safe replacements for one ``EnvelopeModel``.

    ``controls`` are the input dimensions a setpoint may change (the rates); the others are the
    measured state. ``anchor`` gives the controllable values of the fallback input, assumed
    valid at every state (zero rates for the quadrotor).
    """

    def __init__(self, model, settings: SelectorSettings = SelectorSettings(), controls=(3, 4, 5), anchor=None):
        self.model = model
        self.settings = settings
        dim = model.box.dim
        self.controls = np.asarray(controls, int)
        if self.controls.size == 0 or np.any(self.controls < 0) or np.any(self.controls >= dim):
            raise ValueError(f"controls {list(controls)} must index the {dim} input dimensions")
        self.states = np.setdiff1d(np.arange(dim), self.controls)
        self.anchor = np.zeros(self.controls.size) if anchor is None else np.asarray(anchor, float)
        svm = model.svm
        sv = np.asarray(svm.support_vectors, float)
        self._gamma = float(svm.gamma)
        self._coef = np.asarray(svm.dual_coef, float)
        self._b = float(svm.intercept)
        # the candidates' kernels run in float32 (half the cost of the exponentials); the pick is
        # confirmed with the model's own float64 decision before it is returned
        self._sv_c, self._sv_s = sv[:, self.controls].astype(np.float32), sv[:, self.states].astype(np.float32)
        self._sv_c2, self._sv_s2 = (self._sv_c ** 2).sum(1), (self._sv_s ** 2).sum(1)
        self._coef32 = self._coef.astype(np.float32)
        self._lo, self._hi = model.box.lo, model.box.hi
        self._critic = model.critic
        n_s = self.states.size
        self._state_cross = (None if settings.sigma_state <= 0 or n_s == 0 else
                             settings.sigma_state * np.vstack([np.eye(n_s), -np.eye(n_s)]))
        self._critic32 = None if self._critic is None else self._critic.astype(np.float32)

    # ------------------------------------------------------------------ building blocks
    def _unit(self, a):
        return 2.0 * (a - self._lo) / (self._hi - self._lo) - 1.0

    def _kernel(self, x, sv, sv2):
        x = np.asarray(x, np.float32)
        d2 = (x * x).sum(1)[:, None] + sv2[None, :] - np.float32(2.0) * (x @ sv.T)
        np.maximum(d2, np.float32(0.0), out=d2)
        d2 *= np.float32(-self._gamma)
        return np.exp(d2, out=d2)

    def decisions(self, controls_unit, states_unit) -> np.ndarray:
        """SVM decisions of every control row combined with every state row, ``(n_c, n_s)``
        (float32 kernels: within ~1e-3 of the model's decision, enough to rank candidates)."""
        kc = self._kernel(controls_unit, self._sv_c, self._sv_c2)
        ks = self._kernel(states_unit, self._sv_s, self._sv_s2)
        return (kc @ (self._coef32[:, None] * ks.T)).astype(float) + self._b

    def _in_box(self, a):
        return np.all((a >= self._lo) & (a <= self._hi), axis=-1)

    def _rbar_unit(self, x_unit):
        """The critic's ``rbar`` in float32 (half the time of float64 for the few hundred points
        of a decision), moved ``_F32_GUARD`` towards zero so that rounding can only make a
        certificate stricter (|rbar| is what clears a bound)."""
        r = self._critic32.reward(x_unit).astype(float)
        return np.sign(r) * np.maximum(np.abs(r) - _F32_GUARD, 0.0)

    def path_min(self, a) -> np.ndarray:
        """Smallest ``|rbar|`` on the segment anchor → each row of ``a`` (``(n,)``)."""
        a = np.atleast_2d(np.asarray(a, float))
        if self._critic is None:
            return np.full(a.shape[0], np.inf)
        return np.abs(self._path_rbar(a)).min(axis=1)

    def _path_rbar(self, a, extra=None) -> np.ndarray:
        """``rbar`` at ``path_points + 1`` points of each segment anchor → row of ``a``, ``(n, k + 1)``;
        the last column is ``a`` itself (``k = 0``: ``a`` alone), in one critic evaluation. With
        ``extra`` (points), one flat array: the paths, then ``rbar`` at the extra points."""
        k = self.settings.path_points
        if k == 0:
            pts = a
        else:
            s = np.arange(0, k + 1, dtype=float) / k  # includes the anchor (s = 0) and the input (s = 1)
            pts = np.repeat(a[:, None, :], k + 1, axis=1)
            delta = a[:, self.controls] - self.anchor
            pts[:, :, self.controls] = self.anchor + s[None, :, None] * delta[:, None, :]
            pts = pts.reshape(-1, a.shape[1])
        if extra is not None:
            return self._rbar_unit(self._unit(np.vstack([pts, extra])))
        return self._rbar_unit(self._unit(pts)).reshape(a.shape[0], k + 1)

    def _candidate_bound(self) -> float:
        s = self.settings
        return s.error_bound if s.candidate_bound is None else s.candidate_bound

    # ------------------------------------------------------------------ the fast path
    def check(self, a) -> Check:
        """Certify one input (module docstring, 1–3)."""
        a = np.asarray(a, float).reshape(-1)
        in_box = bool(self._in_box(a))
        decision = float(self.model.decision_function(a[None, :])[0])
        rbar, pmin = float("nan"), float("nan")
        if self._critic is not None:
            if in_box and decision >= 0.0:  # one critic evaluation: the path ends at a
                path = self._path_rbar(a[None, :])[0]
                rbar, pmin = float(path[-1]), float(np.abs(path).min())
            else:
                rbar = float(self._rbar_unit(self._unit(a[None, :]))[0])
        else:
            pmin = float("inf")
        certified = in_box and decision >= 0.0 and pmin >= self.settings.error_bound
        if certified and self._state_cross is not None:
            # the measured state is a few ms old and noisy: the request must stay valid at the
            # state +- sigma_state along each measured axis too (at large pitch the Euler rates of
            # a body-rate request swing fast with the angles)
            states = np.repeat(a[None, :], len(self._state_cross), axis=0)
            states[:, self.states] += self._state_cross
            unit = self._unit(np.vstack([a[None, :], states]))
            certified = bool(self.decisions(unit[:1, self.controls], unit[1:, self.states]).min() >= 0.0)
        return Check(in_box, decision, rbar, pmin, bool(certified))

    # ------------------------------------------------------------------ the selector
    def select(self, a, rng: np.random.Generator) -> Selection:
        """The safe input to send in place of request ``a`` (or ``Selection.a is None``)."""
        a = np.asarray(a, float).reshape(-1)
        if not np.all(np.isfinite(a)):
            return Selection(None, "none", float("nan"), float("nan"), float("nan"), 0)
        if self.settings.mode == "paper":
            return self._select_paper(a, rng)
        return self._select_minimax(a, rng)

    def _candidates(self, a, rng, line: int) -> np.ndarray:
        s = self.settings
        c0 = a[self.controls]
        cand = np.repeat(a[None, :], 1 + line + s.candidates, axis=0)
        ctrl = cand[:, self.controls]  # rows: the request, the line to the anchor, the perturbations
        if line:
            t = np.arange(1, line + 1, dtype=float) / (line + 1)
            ctrl[1: 1 + line] = c0 + t[:, None] * (self.anchor - c0)
        if s.candidates:
            ctrl[1 + line:] += rng.normal(0.0, s.sigma_alpha, size=(s.candidates, c0.size))
        cand[:, self.controls] = ctrl
        return cand

    def _select_minimax(self, a, rng) -> Selection:
        s = self.settings
        cand = self._candidates(a, rng, s.line_candidates)
        states = np.repeat(a[None, self.states], s.state_perturbations + 1, axis=0)
        if s.state_perturbations:
            states[1:] += rng.normal(0.0, s.sigma_state, size=(s.state_perturbations, self.states.size))
        unit_c = self._unit(cand)
        full_states = np.repeat(a[None, :], states.shape[0], axis=0)
        full_states[:, self.states] = states
        unit_s = self._unit(full_states)[:, self.states]
        dec = self.decisions(unit_c[:, self.controls], unit_s)
        nominal, worst = dec[:, 0], dec.min(axis=1)
        dist = np.linalg.norm(cand[:, self.controls] - a[self.controls], axis=1)
        eligible = self._in_box(cand) & (nominal >= 0.0)
        robust = np.flatnonzero(eligible & (worst >= 0.0))
        paths = _PathMinima(self, cand, eligible, s.line_candidates)
        pick = self._first_certified(cand, robust[np.argsort(dist[robust], kind="stable")], paths)
        if pick is not None:
            kind = "request" if pick == 0 else "closest"
        else:
            rest = np.flatnonzero(eligible & (worst < 0.0))
            pick = self._first_certified(cand, rest[np.argsort(-worst[rest], kind="stable")], paths)
            kind = "best_worst_case"
        if pick is None:
            return Selection(None, "none", float("nan"), float(worst.max()), float("nan"), len(cand))
        rbar = paths.rbar_at(pick)
        return Selection(cand[pick].copy(), kind, float(dist[pick]), float(worst[pick]), rbar, len(cand))

    def _first_certified(self, cand, order, paths: "_PathMinima"):
        """First index in ``order`` that the path check certifies and the exact SVM confirms."""
        bound = self._candidate_bound()
        order = np.asarray(order, int)
        while order.size:
            pending = paths.pending[order]
            hit = np.flatnonzero(pending | (paths.value[order] >= bound))
            if hit.size == 0:
                return None
            order = order[hit[0]:]
            if pending[hit[0]]:
                paths.walk(order)  # the next pending paths, in this order
                continue
            i = int(order[0])
            # the factorized kernel rounds differently from the model's own decision: confirm
            if self.model.decision_function(cand[i: i + 1])[0] >= 0.0:
                return i
            order = order[1:]
        return None

    def _select_paper(self, a, rng) -> Selection:
        """Algorithm 2, lines 1–13, vectorized (strict ``>`` keeps the first maximum)."""
        cand = self._candidates(a, rng, 0)
        valid = self._in_box(cand) & (self.model.decision_function(cand) >= 0.0)
        r = np.abs(self._rbar_unit(self._unit(cand))) if self._critic is not None else np.zeros(len(cand))
        better = valid[1:] & (r[1:] > r[0])
        pick = 1 + int(np.argmax(np.where(better, r[1:], -np.inf))) if better.any() else 0
        if not valid[pick]:
            return Selection(None, "none", float("nan"), float("nan"), float("nan"), len(cand))
        dist = float(np.linalg.norm(cand[pick, self.controls] - a[self.controls]))
        dec = float(self.model.decision_function(cand[pick: pick + 1])[0])
        rbar = float(-r[pick]) if self._critic is not None else float("nan")
        return Selection(cand[pick].copy(), "request" if pick == 0 else "paper", dist, dec, rbar, len(cand))


class _PathMinima:
    """``path_min`` of the minimax candidates, computed as the search needs it, in few critic calls.

    One evaluation covers the anchor, the request's own segment (``path_points + 1`` points) and
    the end point of every eligible candidate. That settles most candidates at once: an anchor
    below the bound certifies nothing (every path starts there); the line candidates lie on the
    request's segment, so their paths are its sub-segments, at the request's spacing plus the end
    point (the same resolution as the request's own check); a candidate whose end point is below
    the bound fails. Only the perturbed candidates that pass their end point need a path of their
    own, walked closest first in batches of 4, 8, 16, ..., at most ``max_path_checks`` of them per
    decision: the rest count as uncertified, so a decision costs a bounded number of critic points.
    """

    def __init__(self, sel: "Selector", cand: np.ndarray, eligible: np.ndarray, n_line: int):
        self.sel, self.cand = sel, cand
        n = len(cand)
        self.value = np.full(n, np.nan)
        self.ends = np.full(n, np.nan)  # signed rbar at each candidate
        self.pending = np.zeros(n, bool)
        self.budget = sel.settings.max_path_checks
        self.batch = _CHUNK
        if sel._critic is None:
            self.value[:] = np.inf
            return
        idx = np.flatnonzero(eligible)
        if idx.size == 0:
            return
        k = sel.settings.path_points
        if k == 0:
            self.ends[idx] = sel._rbar_unit(sel._unit(cand[idx]))
            self.value[idx] = np.abs(self.ends[idx])
            return
        # one critic call: the request's segment s = 0 (anchor) .. 1 (the request), then the ends
        r = sel._path_rbar(cand[:1], extra=cand[idx])
        self.ends[idx] = r[k + 1:]
        r = np.abs(r)
        grid, ends = r[: k + 1], r[k + 1:]
        bound = sel._candidate_bound()
        if grid[0] < bound:  # the anchor itself: no path can be certified
            self.value[idx] = np.minimum(ends, grid[0])
            return
        self.value[idx] = ends
        running = np.minimum.accumulate(grid)
        line = idx[(idx >= 1) & (idx <= n_line)]  # c_j = request + t (anchor - request): s = 1 - t
        last = np.searchsorted(np.arange(k + 1) / k, 1.0 - line / (n_line + 1), side="right") - 1
        self.value[line] = np.minimum(self.value[line], running[last])
        if idx[0] == 0:
            self.value[0] = running[-1]
        other = idx[idx > n_line]
        self.pending[other] = self.value[other] >= bound

    def rbar_at(self, i: int) -> float:
        """The critic's signed estimate at eligible candidate ``i`` (NaN without a critic)."""
        return float(self.ends[i])

    def walk(self, order: np.ndarray) -> None:
        """Walk the paths of the next pending candidates of ``order`` (4, then 8, 16, ...); once
        the budget is spent, every pending candidate counts as uncertified."""
        todo = order[self.pending[order]][: min(self.batch, self.budget)]
        if todo.size == 0:
            self.value[self.pending] = -np.inf
            self.pending[:] = False
            return
        self.batch *= 2
        self.budget -= todo.size
        self.value[todo] = self.sel.path_min(self.cand[todo])  # its end point included
        self.pending[todo] = False
