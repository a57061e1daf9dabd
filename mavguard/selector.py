"""The setpoint selector: is a requested input safe, and if not, which safe input is closest?

Paper Section V.A: the SVM says which side of the boundary an input is on, the critic ``rbar``
estimates how far (``|rbar| ~ |f_hat|``, eq. 11), and Theorem 2 trusts the side only where the
critic's distance clears its maximum error ``r_err_max``. We certify an input ``a`` when

1. it lies in the box the model was trained on (outside it the SVM extrapolates),
2. the SVM calls it valid at the measured state and at perturbations of it: ``+-sigma_state``
   along each measured axis and ``M`` random ``N(0, sigma_state)`` ones, drawn once per measured
   state (ours: the state is a few ms old and noisy by the time the setpoint flies), and
3. ``|rbar| >= error_bound`` at ``a`` *and along the segment from the anchor to ``a``* in the
   controllable dimensions. The anchor is the fallback input (zero rates), valid by construction.
   If the truth crossed the boundary on the way from a valid point to ``a``, the SVM that calls
   ``a`` valid is wrong there (far from the boundary, where Theorem 2 at the single point ``a``
   cannot catch it). The segment is checked at ``path_points + 1`` points ``s_0 .. s_k``, and
   soundly in between: if ``f_hat`` changes at most at rate ``L`` per unit of the controls
   (``margin_lipschitz``) and the critic errs by at most ``b``, ``|f| >= |rbar_i| - b`` at each
   point, and a zero between two points ``h`` apart needs ``|f_i| + |f_(i+1)| <= L h``. So the
   path clears the bound when every pair of neighbours has
   ``(|rbar_i| + |rbar_(i+1)|) / 2 - L h / 2 >= b``. ``path_points = 0`` is Theorem 2 at ``a``
   alone. The argument holds for any path from a valid point; a replacement the selector picks
   may be joined to the request's own certified segment instead (`_PathMinima.walk`). (Before
   this rule a fixed 8-point grid let a replacement through whose segment crossed
   ``|phi_dot| = 2.5`` between two points, once the critic's bound came down to 0.11.)

``minimax`` mode (DESIGN.md): the candidates are the request, ``line_candidates`` points on the
segment from the request to the anchor, and ``D`` perturbations ``request + N(0, sigma_alpha)`` of
the controllable dimensions. Each is scored by its worst SVM decision over the states of 2.
Among certified candidates whose worst case is valid the closest to the request wins; else the
certified one with the best worst case; else nothing (the caller sends its fallback).

``paper`` mode is Algorithm 2 literally: among the ``D`` perturbations the SVM calls valid, the
one of largest ``|rbar|`` if it beats the request's (eq. 15), returned only if the SVM calls it
valid.

Speed: the RBF kernel factorizes over the split into state and control dimensions,
``k(x, sv) = k_s(x_s, sv_s) k_c(x_c, sv_c)`` (also with the model's per-dimension scale), so the ``n_candidates x n_states`` decisions cost
``(n_candidates + n_states) x n_sv`` exponentials, in float64 (float32 for the search's many
candidates, whose pick is confirmed in float64). The state half at the measured state is
computed once per ATTITUDE and shared by the check and the selection. The large array operations
(the kernels' matmuls and exponentials, the critic's layers) are numpy; the many small ones
between them are compiled loops (`mavguard.loops`). Randomness comes in as a Generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import loops

MODES = ("minimax", "paper")
_DEC_GUARD = 1e-9  # the factorized kernel rounds differently from the model's decision (observed < 1e-12)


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
    """M: random perturbations of the measured dimensions, beside the ``+-sigma_state`` cross, that
    every input is judged at (the worst case); drawn once per measured state."""
    sigma_state: float = 0.02
    """Spread of the state perturbations, physical units of the measured dimensions."""
    seed: int = 0
    """Seeds the random state perturbations (the candidates' randomness comes with each call)."""
    path_points: int = 24
    """Critic checks on the segment anchor → input, less one; 0 checks the input alone (Theorem 2).
    More points let inputs nearer the boundary through (the pair rule of 3. costs ``L h / 2``)."""
    margin_lipschitz: float | None = None
    """``L`` of 3.: the largest rate of change of ``f_hat`` per unit of the controls (Euclidean,
    physical units); ``None`` estimates it from the critic (`estimate_lipschitz`)."""
    error_bound: float = 0.0
    """The critic's error bound of Theorem 2 for a request checked as it is, in reward units."""
    candidate_bound: float | None = None
    """The bound a replacement the selector picks must clear (``None``: ``error_bound``). It may
    be stricter: the closest certified candidate is chosen *because* it sits at the edge of the
    certified set, where the critic most overstates the distance (a winner's curse), while a
    request arrives without that selection."""
    max_path_checks: int = 16
    """Perturbed candidates whose own path is checked per decision, at most (bounds the worst case;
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
        if self.margin_lipschitz is not None and not (self.margin_lipschitz >= 0.0):
            raise ValueError("margin_lipschitz must be >= 0")


@dataclass(frozen=True)
class Check:
    """How one input fares: the fast path of the filter."""

    in_box: bool
    decision: float
    """SVM decision value (>= 0 is valid)."""
    rbar: float
    """Critic estimate at the input (NaN without a critic, or when the SVM already rejects it)."""
    path_min: float
    """What the segment anchor → input clears (3.: the smallest pair value, and ``|rbar|`` at the
    input; inf without a critic; NaN when not needed)."""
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


def _as_slice(index: np.ndarray):
    """A slice for contiguous indices (indexing by it is a view), else the index array."""
    if index.size and np.array_equal(index, np.arange(index[0], index[0] + index.size)):
        return slice(int(index[0]), int(index[0]) + index.size)
    return index


_NO_VALUES, _NO_NOISE, _NO_ROWS = np.empty(0), np.empty((0, 0)), np.empty(0, np.int64)  # typed empties for the loops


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
        self._s = _as_slice(self.states)  # a view where contiguous
        self.anchor = np.zeros(self.controls.size) if anchor is None else np.asarray(anchor, float)
        svm = model.svm
        sv = np.asarray(svm.support_vectors, float)
        ks = np.asarray(svm.scale, float)
        if np.any(ks != 1.0):  # an ARD kernel: the kernel's coordinates are the unit ones times the scale
            sv = sv * ks
        self._ks_c, self._ks_s = ks[self.controls], ks[self.states]
        self._gamma = float(svm.gamma)
        self._coef = np.asarray(svm.dual_coef, float)
        self._b = float(svm.intercept)
        self._kc_b, self._ks_b = self._kernel_factor(sv[:, self.controls]), self._kernel_factor(sv[:, self.states])
        # the search's many candidates run in float32 (half the time and memory); the pick is
        # confirmed in float64 (`_decisions64`), as is every request the fast path checks
        self._kc_b32 = self._kc_b.astype(np.float32)
        self._kt = np.ascontiguousarray(self._kc_b.T)  # (n_sv, n_c + 2): one support vector per row
        self._cidx = self.controls.astype(np.int64)
        self._lo, self._hi = model.box.lo, model.box.hi
        self._span = self._hi - self._lo
        self._lo_c, self._scale_c = self._lo[self.controls], 2.0 / self._span[self.controls]
        self._hi_c = self._hi[self.controls]
        # the controls' kernel coordinates as ``(a - klo) * kscale - 1`` (= unit * scale; the unit ones for scale 1)
        self._kscale_c = self._scale_c * self._ks_c
        self._klo_c = self._lo_c + (self._ks_c - 1.0) / self._kscale_c
        self._lo_s, self._scale_s = self._lo[self.states], 2.0 / self._span[self.states]
        self._hi_s = self._hi[self.states]
        self._critic = model.critic
        n_s = self.states.size
        self._state_cross = (None if settings.sigma_state <= 0 or n_s == 0 else
                             settings.sigma_state * np.vstack([np.eye(n_s), -np.eye(n_s)]))
        self._state_rng = np.random.default_rng(settings.seed)
        self._state_key: bytes | None = None
        self._state_rows: np.ndarray | None = None
        self._state_w: np.ndarray | None = None
        self._state_w32: np.ndarray | None = None
        self._path_key: bytes | None = None
        k, n_line = settings.path_points, settings.line_candidates
        self.lipschitz = (settings.margin_lipschitz if settings.margin_lipschitz is not None
                          else (estimate_lipschitz(model, self.controls) if self._critic is not None else 0.0))
        self._path_s = np.arange(k + 1, dtype=float) / max(k, 1)
        # line candidate j = request + t_j (anchor - request), t_j = j / (n_line + 1), sits at s = 1 - t_j
        # of the request's segment: its path is the segment's grid up to the last point before it
        self._line_t = np.arange(1, n_line + 1, dtype=float) / (n_line + 1)
        self._line_last = (np.searchsorted(np.arange(k + 1) / max(k, 1), 1.0 - np.arange(n_line + 1) / (n_line + 1),
                                           side="right") - 1).astype(np.int64)
        self._path: np.ndarray | None = None
        loops.warm()  # compiled (or loaded from the cache) now, not at the first setpoint

    # ------------------------------------------------------------------ building blocks
    def _unit(self, a):
        return 2.0 * (a - self._lo) / (self._hi - self._lo) - 1.0

    def _kernel_factor(self, sv):
        """``B`` with ``[x, |x|^2, 1] @ B = -gamma |x - sv|^2`` for every support vector (one matmul,
        then clip and exp in place: a third of the passes over the ``n x n_sv`` array)."""
        g = self._gamma
        return np.vstack([2.0 * g * sv.T, np.full((1, len(sv)), -g), -g * (sv * sv).sum(1)[None, :]])

    @staticmethod
    def _kernel(x, factor):
        n, d = x.shape
        xa = np.empty((n, d + 2), factor.dtype)
        xa[:, :d] = x
        xa[:, d] = (x * x).sum(1)
        xa[:, d + 1] = 1.0
        e = xa @ factor
        np.minimum(e, 0.0, out=e)  # -gamma |x - sv|^2 <= 0, against round-off
        return np.exp(e, out=e)

    def _state_weights(self, states_unit) -> np.ndarray:
        """``dual_coef * k_s(state rows)``, ``(n_sv, n_rows)``: the state half of the decisions."""
        return self._coef[:, None] * self._kernel(states_unit, self._ks_b).T

    def _measured(self, state) -> np.ndarray:
        """The state half at the states an input at measured ``state`` is judged at, ``(n_sv, n_rows)``:
        the state itself (column 0), the state moved ``+-sigma_state`` along each measured axis, and
        ``M`` random perturbations ``N(0, sigma_state)``. Cached for the latest state (its rows in
        ``_state_rows``): a setpoint's check and its selection share it, and `prepare` computes it
        when the ATTITUDE comes, off the setpoint's path."""
        state = np.asarray(state, float)
        key = state.tobytes()
        if key != self._state_key:
            s = self.settings
            rows = [state[None, :]]
            if self._state_cross is not None:
                rows.append(state + self._state_cross)
            if s.state_perturbations and s.sigma_state > 0:
                rows.append(state + self._state_rng.normal(0.0, s.sigma_state, size=(s.state_perturbations, state.size)))
            self._state_rows = np.vstack(rows)
            w = self._state_weights(self._unit_s(self._state_rows) * self._ks_s)
            self._state_w32 = w.astype(np.float32)  # the search's BLAS call (its layout fixes its rounding)
            self._state_w = np.ascontiguousarray(w)  # one support vector per row, for `loops.dec_row64`
            self._state_key = key
        return self._state_w

    def _decisions64(self, a) -> np.ndarray:
        """The SVM decisions in float64 (the model's own, up to rounding) of input ``a``'s controls
        at each state it is judged at (`_measured`; column 0: the measured state)."""
        w = self._measured(a[self._s])
        return loops.dec_row64(a, self._cidx, self._klo_c, self._kscale_c, self._kt, w, self._b)

    def prepare(self, state) -> None:
        """Compute the state half for a new measured state ahead of the setpoints that will use it."""
        self._measured(state)

    def _unit_s(self, x):
        return (x - self._lo_s) * self._scale_s - 1.0

    def decisions(self, controls_unit, states_unit) -> np.ndarray:
        """SVM decisions of every control row combined with every state row, ``(n_c, n_s)``, by the
        factorized kernel (equal to the model's decision up to float64 rounding)."""
        kc = self._kernel(np.asarray(controls_unit, float) * self._ks_c, self._kc_b)
        return kc @ self._state_weights(np.asarray(states_unit, float) * self._ks_s) + self._b

    def _in_box(self, a):
        return np.all((a >= self._lo) & (a <= self._hi), axis=-1)

    def _rbar_unit(self, x_unit):
        """The critic's ``rbar`` at normalized inputs."""
        return self._critic.reward(x_unit)

    def path_min(self, a) -> np.ndarray:
        """What the segment anchor → each row of ``a`` clears (``(n,)``, module docstring 3.)."""
        a = np.ascontiguousarray(np.atleast_2d(np.asarray(a, float)))
        if self._critic is None:
            return np.full(a.shape[0], np.inf)
        return loops.path_value(self._path_rbar(a), self._seg_len(a), self.lipschitz)

    def _seg_len(self, a) -> np.ndarray:
        """Length of each row's segment anchor → row in the controls (physical units)."""
        return loops.seg_len(a, self._cidx, self.anchor)

    def _segment_points(self, a) -> np.ndarray:
        """The ``path_points + 1`` points (unit box) of each segment anchor → row of ``a``, the row
        itself last (``path_points = 0``: the row alone), ``(n (k + 1), dim)``."""
        if self.settings.path_points == 0:
            return loops.to_unit(a, self._lo, self._span)
        return loops.segments_unit(a, len(a), self._cidx, self.anchor, self._path_s, self._lo, self._span, _NO_ROWS)

    def _path_rbar(self, a) -> np.ndarray:
        """``rbar`` along each segment anchor → row of ``a`` ``(n, k + 1)`` (`_segment_points`),
        in one critic evaluation."""
        return self._rbar_unit(self._segment_points(a)).reshape(a.shape[0], self.settings.path_points + 1)

    def _request_path(self, a) -> np.ndarray:
        """``_path_rbar`` of one input, kept for the latest one (its selection walks it again)."""
        key = a.tobytes()
        if self._path_key != key:
            self._path, self._path_key = self._path_rbar(a[None, :])[0], key
        return self._path

    def _candidate_bound(self) -> float:
        s = self.settings
        return s.error_bound if s.candidate_bound is None else s.candidate_bound

    # ------------------------------------------------------------------ the fast path
    def check(self, a) -> Check:
        """Certify one input (module docstring, 1–3)."""
        a = np.ascontiguousarray(a, float).reshape(-1)  # one layout: the compiled loops are built for it
        in_box = loops.in_box(a, self._lo, self._hi)
        dec = self._decisions64(a)
        decision = float(dec[0])
        valid = decision >= _DEC_GUARD
        rbar, pmin = float("nan"), float("nan")
        if self._critic is None:
            pmin = float("inf")
        elif in_box and valid:  # one critic evaluation: the path ends at a
            path = self._request_path(a)
            rbar, pmin = float(path[-1]), float(loops.path_value(path[None, :], self._seg_len(a[None, :]), self.lipschitz)[0])
        # the measured state is a few ms old and noisy: the input must stay valid at the perturbed
        # states too (at large pitch the Euler rates of a body-rate request swing fast with the angles)
        certified = in_box and valid and pmin >= self.settings.error_bound and float(dec.min()) >= _DEC_GUARD
        return Check(in_box, decision, rbar, pmin, bool(certified))

    # ------------------------------------------------------------------ the selector
    def select(self, a, rng: np.random.Generator) -> Selection:
        """The safe input to send in place of request ``a`` (or ``Selection.a is None``)."""
        a = np.ascontiguousarray(a, float).reshape(-1)  # one layout: the compiled loops are built for it
        if not np.all(np.isfinite(a)):
            return Selection(None, "none", float("nan"), float("nan"), float("nan"), 0)
        if self.settings.mode == "paper":
            return self._select_paper(a, rng)
        return self._select_minimax(a, rng)

    def _candidates(self, a, rng, line: int) -> np.ndarray:
        """Rows: the request, ``line`` points on its segment to the anchor, the ``D`` perturbations."""
        s = self.settings
        t = self._line_t if line == len(self._line_t) else np.arange(1, line + 1, dtype=float) / (line + 1)
        noise = rng.normal(0.0, s.sigma_alpha, size=(s.candidates, self._cidx.size)) if s.candidates else _NO_NOISE
        return loops.candidates(a, self._cidx, t, self.anchor, noise)

    def _select_minimax(self, a, rng) -> Selection:
        s = self.settings
        cand = self._candidates(a, rng, s.line_candidates)
        if not loops.in_box(a[self._s], self._lo_s, self._hi_s):  # the measured state is outside the box
            return Selection(None, "none", float("nan"), float("nan"), float("nan"), len(cand))
        self._measured(a[self._s])  # every candidate is judged at the states its request is checked at
        e = loops.search_rows32(cand, self._cidx, self._klo_c, self._kscale_c) @ self._kc_b32
        dec32 = np.exp(e, out=e) @ self._state_w32  # (candidate, state) decisions less the intercept
        worst, dist, order, rest, first = loops.rank(dec32, self._b, cand, self._cidx, self._lo_c, self._hi_c)
        paths = _PathMinima(self, cand, s.line_candidates, first)
        pick = self._first_certified(cand, order, paths)
        if pick is not None:
            kind = "request" if pick == 0 else "closest"
        else:
            pick = self._first_certified(cand, rest, paths)
            kind = "best_worst_case"
        if pick is None:
            return Selection(None, "none", float("nan"), float(worst.max()), float("nan"), len(cand))
        rbar = paths.rbar_at(pick)
        return Selection(cand[pick].copy(), kind, float(dist[pick]), float(worst[pick]), rbar, len(cand))

    def _first_certified(self, cand, order, paths: "_PathMinima"):
        """First index in ``order`` whose path clears the candidate bound (end points evaluated and
        paths walked as the search reaches them) and that the float64 SVM confirms."""
        i = 0
        while i < order.size:
            paths.settle(order, i)  # end points not evaluated yet (the first search's are, with the request's path)
            i = loops.first_clear(order, i, paths.value, paths.pending, paths.bound)
            if i < 0:
                return None
            j = int(order[i])
            if paths.pending[j]:
                paths.walk(order, i)  # the next pending paths, in this order
                continue
            # the float32 kernels of the search round differently from the model's decision: confirm
            if self._decisions64(cand[j])[0] >= _DEC_GUARD:
                return j
            i += 1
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


def estimate_lipschitz(model, controls=(3, 4, 5), n: int = 2000, step: float = 0.02, safety: float = 1.25,
                       seed: int = 0) -> float:
    """``L`` of the module docstring's 3., from the critic: the largest norm of the gradient of
    ``|rbar|`` in the controls (central differences of ``step`` in physical units) over ``n``
    seeded uniform inputs in the box, times ``safety`` for what the sample missed. The critic's
    slope stands in for the truth's (the QoI critic's is the known limits' over smooth QoIs)."""
    controls = np.asarray(controls, int)
    a = model.box.uniform(n, np.random.default_rng(seed))
    grad2 = np.zeros(n)
    for c in controls:
        hi, lo = a.copy(), a.copy()
        hi[:, c] += step
        lo[:, c] -= step
        d = (np.abs(model.critic_reward(hi)) - np.abs(model.critic_reward(lo))) / (2.0 * step)
        grad2 += d * d
    return float(safety * np.sqrt(grad2.max()))


class _PathMinima:
    """``path_min`` of the minimax candidates, computed as the search needs it, in few critic calls.

    One critic call covers the request's own segment (``path_points + 1`` points from the anchor)
    and the end points of every candidate of the first search (the robust ones; a second search,
    over the rest, evaluates theirs when it starts): a critic call costs more than its points do
    (evaluating 16 first and the rest when needed took a second call in 12 % of decisions). The
    line candidates lie on the request's segment, so their paths are its sub-segments: the pair
    rule over its grid up to the last point before them, then the pair (that point, their end
    point), at most the request's spacing apart. A candidate whose end point is below the bound
    fails. Only the perturbed candidates that pass their end point need a path of their own (`walk`:
    joined to the request's certified segment, one critic call for all of them, at most
    ``max_path_checks``), so a decision costs a bounded number of critic points.
    """

    def __init__(self, sel: "Selector", cand: np.ndarray, n_line: int, first: np.ndarray):
        self.sel, self.cand, self.n_line = sel, cand, n_line
        # the smallest |rbar| on each path so far and the signed rbar at each candidate (NaN: end
        # not evaluated), and whether its end clears the bound but its own path is not walked yet
        self.value, self.ends, self.pending = loops.search_state(len(cand))
        self.budget = sel.settings.max_path_checks
        self.bound = sel._candidate_bound()
        self.grid = self.running = _NO_VALUES  # path_points = 0: Theorem 2 at the point alone
        self.m_star, self.seg = 0, 0.0
        if sel._critic is None:
            self.value[:] = np.inf
            return
        k = sel.settings.path_points
        if k == 0:
            return
        if sel._path_key == cand[0].tobytes() or first.size == 0:
            grid, ends = sel._request_path(cand[0]), None
        else:  # one critic call: the request's segment s = 0 (the anchor) .. 1 (the request), then the first ends
            r = sel._rbar_unit(loops.segments_unit(cand, 1, sel._cidx, sel.anchor, sel._path_s, sel._lo, sel._span, first))
            grid, ends = r[: k + 1], r[k + 1:]
        self.ends[0] = grid[-1]
        self.grid = np.abs(grid)
        # the pair rule along the request's segment, cumulative; certified up to grid point m_star
        self.running, self.m_star, self.value[0], self.seg = loops.segment_running(
            self.grid, cand[0], sel._cidx, sel.anchor, sel.lipschitz, self.bound)
        if ends is not None:
            self._set_ends(first, ends)

    def settle(self, order: np.ndarray, start: int) -> None:
        """Evaluate the end points of the candidates in ``order[start:]`` not evaluated yet (one critic call)."""
        idx = loops.unevaluated(order, start, self.value)
        if idx.size:
            sel = self.sel
            self._set_ends(idx, sel._rbar_unit(loops.pick_rows_unit(self.cand, idx, sel._lo, sel._span)))

    def _set_ends(self, idx, ends) -> None:
        sel = self.sel
        loops.set_ends(idx, ends, self.value, self.ends, self.pending, self.grid, self.running, self.seg,
                         self.n_line, sel._line_last, sel.lipschitz, self.bound)

    def rbar_at(self, i: int) -> float:
        """The critic's signed estimate at candidate ``i`` (NaN without a critic)."""
        return float(self.ends[i])

    def walk(self, order: np.ndarray, start: int) -> None:
        """Certify the pending candidates of ``order[start:]`` (the first ``max_path_checks`` of them,
        in one critic call; the rest count as uncertified) by a path of their own, module docstring 3.

        Ours: the path need not be the straight segment from the anchor. Any path from a valid
        point along which the pair rule holds shows the truth did not cross the boundary, and the
        request's segment is certified up to its grid point ``m*`` (every pair before it passes).
        So a perturbed candidate ``c`` (near the request, beyond ``m*`` on its segment) is joined
        there: anchor -> ``g_m*`` along the request's segment (already evaluated), then the short
        segment ``g_m* -> c`` at about the request's spacing. That costs a few critic points per
        candidate where the straight segment costs ``path_points``, and its allowance ``L h / 2``
        is smaller, so candidates nearer the boundary are certified too."""
        sel = self.sel
        todo, pts, length, kk = loops.walk_points(order, start, self.pending, self.value, self.budget, self.cand,
                                                    sel._cidx, sel.anchor, self.m_star, sel.settings.path_points,
                                                    self.seg, sel._lo, sel._span)
        if todo.size == 0:
            return
        self.budget -= todo.size
        inner = sel._rbar_unit(pts) if len(pts) else _NO_VALUES
        loops.walk_finish(todo, inner, length, kk, self.ends, self.value, self.grid, self.running, self.m_star,
                            sel.lipschitz)


