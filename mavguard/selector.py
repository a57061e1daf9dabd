"""The setpoint selector: is a requested input safe, and if not, which safe input is closest?

Paper Section V.A: the SVM says which side of the boundary an input is on, the critic ``rbar``
estimates how far (``|rbar| ~ |f_hat|``, eq. 11), and Theorem 2 trusts the side only where the
critic's distance clears its maximum error ``r_err_max``. We certify an input ``a`` when

1. it lies in the box the model was trained on (outside it the SVM extrapolates),
2. the SVM calls it valid at the measured state and at perturbations of it: ``+-sigma_state``
   along each measured axis and ``M`` random ``N(0, sigma_state)`` ones, drawn once per measured
   state (ours: the state is a few ms old and noisy by the time the setpoint flies), and
3. ``|rbar| >= error_bound`` at ``a`` *and along the segment from the anchor (the fallback input, zero
   rates) to ``a``* in the controllable dimensions, by the pair rule of `mavguard.certificate`
   (``path_points = 0``: Theorem 2 at ``a`` alone), and the model's sign gate, if any, is sure of ``a``;
   sure by its ``sure_k``, the bound is not asked and the path clears 0 (`PathCertificate.certifies`).

``minimax`` mode (DESIGN.md): the candidates are the request, ``line_candidates`` points on the segment
from the request to the anchor, and ``D`` perturbations ``request + N(0, sigma_alpha)`` of the
controllable dimensions. Each is scored by its worst SVM decision over the states of 2. Among certified
candidates whose worst case is valid the closest to the request wins; else the certified one with the
best worst case; where none clears the candidate bound, the same search with the gate at its ``sure_k``
in the bound's place (as for a request); else nothing (the caller sends its fallback).

``paper`` mode is Algorithm 2 literally: among the ``D`` perturbations the SVM calls valid, the one of
largest ``|rbar|`` if it beats the request's (eq. 15), returned only if the SVM calls it valid.

Speed: the SVM's kernel is factored over states and controls (`mavguard.svm_kernel`), its state half once per
ATTITUDE; the search scores in float32, confirms its pick in float64 at the measured state; small loops compiled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import loops
from .box import unit_coordinates
from .certificate import PathCertificate, PathMinima, estimate_lipschitz  # estimate_lipschitz: public here too
from .svm_kernel import DEC_GUARD, JudgedStates, factored_kernel

MODES = ("minimax", "paper")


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
    """The bound a replacement the selector picks must clear (``None``: ``error_bound``). It may be
    stricter: the closest certified candidate is chosen *because* it sits at the edge of the certified
    set, where the critic most overstates the distance (a winner's curse); a request is not selected."""
    max_path_checks: int = 16
    """Perturbed candidates whose own path is checked per decision, at most (bounds the worst case;
    the request and the line candidates need none of their own, see `certificate.PathMinima`)."""

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r} is not one of {MODES}")
        for name in ("candidates", "line_candidates", "state_perturbations", "path_points", "max_path_checks"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        for name in ("candidate_bound", "sigma_alpha", "sigma_state", "error_bound", "margin_lipschitz"):
            value = getattr(self, name)
            if not (value is None and name in ("candidate_bound", "margin_lipschitz")) and not (value >= 0.0):
                raise ValueError(f"{name} must be >= 0")


@dataclass(slots=True)  # not frozen: a frozen __init__ costs ~1 us more, on the setpoint's path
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


@dataclass(slots=True)  # not frozen: a frozen __init__ costs ~1 us more, on the setpoint's path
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


_NO_LINE, _NO_NOISE = np.empty(0), np.empty((0, 0))  # typed empties for the loops: no such candidates


class Selector:
    """Certifies inputs and picks safe replacements for one ``EnvelopeModel``.

    ``controls`` are the input dimensions a setpoint may change (the rates); the others are the
    measured state. ``anchor`` gives the controllable values of the fallback input, assumed
    valid at every state (zero rates for the quadrotor). Its parts: ``kernel`` (`factored_kernel`'s: one
    SVM's or an intersection's), ``judged`` (`JudgedStates`), ``certificate`` (`PathCertificate`)."""

    def __init__(self, model, settings: SelectorSettings = SelectorSettings(), controls=(3, 4, 5), anchor=None):
        self.model, self.settings, s = model, settings, settings
        self.kernel = factored_kernel(model.svm, model.box, controls)  # checks the controls
        self.controls, self.states, self._s = self.kernel.controls, self.kernel.states, self.kernel.state_index
        self.anchor = np.zeros(self.controls.size) if anchor is None else np.asarray(anchor, float)
        self.judged = JudgedStates(self.kernel, s.sigma_state, s.state_perturbations, s.seed)
        self.lipschitz = (s.margin_lipschitz if s.margin_lipschitz is not None
                          else (estimate_lipschitz(model, self.controls) if model.critic is not None else 0.0))
        self.certificate = PathCertificate(model.critic, model.box, self.controls, self.anchor, s.path_points,
                                           s.line_candidates, self.lipschitz, model.gate)
        self._lo, self._hi, self._cidx = model.box.lo, model.box.hi, self.controls
        self._bound = s.error_bound if s.candidate_bound is None else s.candidate_bound  # a replacement's
        self._line_t = np.arange(1, s.line_candidates + 1, dtype=float) / (s.line_candidates + 1)
        loops.warm()  # compiled (or loaded from the cache) now, not at the first setpoint

    def prepare(self, state) -> None:
        """Compute the state half for a new measured state ahead of the setpoints that will use it."""
        self.judged.weights(state)

    def decisions(self, controls_unit, states_unit) -> np.ndarray:
        """SVM decisions of every control row (unit box) at every state row, `FactoredKernel.decisions`."""
        return self.kernel.decisions(controls_unit, states_unit)

    def path_min(self, a) -> np.ndarray:
        """What the segment anchor → each row of ``a`` clears (``(n,)``, `PathCertificate.path_min`)."""
        return self.certificate.path_min(a)

    def check(self, a) -> Check:
        """Certify one input (module docstring, 1–3)."""
        a = np.ascontiguousarray(a, float).reshape(-1)  # one layout: the compiled loops are built for it
        in_box = loops.in_box(a, self._lo, self._hi)
        dec = self.kernel.decisions64(a, self.judged.weights(a[self._s]))  # at every judged state, column 0 measured
        valid = (decision := float(dec[0])) >= DEC_GUARD
        cert, rbar, pmin = self.certificate, float("nan"), float("nan")
        if cert.critic is None:
            pmin = float("inf")
        elif in_box and valid:  # one critic evaluation: the path ends at a
            rbar, pmin = cert.request_value(a)
        # the measured state is a few ms old and noisy: the input must stay valid at the perturbed
        # states too (at large pitch the Euler rates of a body-rate request swing fast with the angles)
        ok = in_box and valid and float(dec.min()) >= DEC_GUARD
        return Check(in_box, decision, rbar, pmin, bool(ok and cert.certifies(a, pmin, self.settings.error_bound)))

    def select(self, a, rng: np.random.Generator, control_bounds=None) -> Selection:
        """The safe input to send in place of request ``a`` (or ``Selection.a is None``).

        ``control_bounds`` ``(lo, hi)``, in the controls' order, narrows the controls a minimax
        candidate may take within the box (the filter's edge look-ahead); ``None``: the box."""
        a = np.ascontiguousarray(a, float).reshape(-1)  # one layout: the compiled loops are built for it
        if not all(map(math.isfinite, a.tolist())):  # a few floats: numpy's isfinite and all cost ten times more
            return Selection(None, "none", float("nan"), float("nan"), float("nan"), 0)
        if self.settings.mode == "paper":
            return self._select_paper(a, rng)
        return self._select_minimax(a, rng, control_bounds)

    def _candidates(self, a, rng, line_t) -> np.ndarray:
        """Rows: the request, the points ``a + t (anchor - a)`` for ``t`` in ``line_t``, the ``D`` perturbations."""
        s = self.settings
        noise = rng.normal(0.0, s.sigma_alpha, size=(s.candidates, self._cidx.size)) if s.candidates else _NO_NOISE
        return loops.candidates(a, self._cidx, line_t, self.anchor, noise)

    def _select_minimax(self, a, rng, control_bounds=None) -> Selection:
        s, kernel = self.settings, self.kernel
        cand = self._candidates(a, rng, self._line_t)
        if not loops.in_box(a[self._s], kernel.lo_s, kernel.hi_s):  # the measured state is outside the box
            return Selection(None, "none", float("nan"), float("nan"), float("nan"), len(cand))
        lo_c, hi_c = (kernel.lo_c, kernel.hi_c) if control_bounds is None else (
            np.maximum(kernel.lo_c, control_bounds[0]), np.minimum(kernel.hi_c, control_bounds[1]))
        self.judged.weights(a[self._s])  # every candidate is judged at the states its request is checked at
        dec32 = kernel.search32(cand, self.judged.w32)  # (candidate, state) decisions less kernel.intercept
        worst, dist, order, rest, first = loops.rank(dec32, kernel.intercept, cand, self._cidx, lo_c, hi_c)
        for bound, sure in ((self._bound, False), (0.0, True)):  # the second only where the first finds none
            order, rest = self.certificate.very_sure_of(cand, order, rest) if sure else (order, rest)  # by sure_k
            paths = PathMinima(self.certificate, cand, first, bound, s.max_path_checks)
            kind = "request" if (pick := self._first_certified(cand, order, paths, sure)) == 0 else "closest"
            if pick is None:
                pick, kind = self._first_certified(cand, rest, paths, sure), "best_worst_case"
            if pick is not None or not self.certificate.gate_waives:
                break
        if pick is None:
            return Selection(None, "none", float("nan"), float(worst.max()), float("nan"), len(cand))
        return Selection(cand[pick].copy(), kind, float(dist[pick]), float(worst[pick]), paths.rbar_at(pick), len(cand))

    def _first_certified(self, cand, order, paths: PathMinima, sure: bool = False):
        """First index in ``order`` whose path clears ``paths.bound`` (end points and paths evaluated as the
        search reaches them) that the float64 SVM confirms and the gate is sure of (``sure``: known to be)."""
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
            if self.kernel.decisions64(cand[j], self.judged.w0)[0] >= DEC_GUARD and (
                    sure or paths.cert.gate_passes(cand[j])):  # the float64 SVM at the measured state, the gate
                return j
            i += 1
        return None

    def _select_paper(self, a, rng) -> Selection:
        """Algorithm 2, lines 1–13, vectorized (strict ``>`` keeps the first maximum)."""
        cand = self._candidates(a, rng, _NO_LINE)
        valid = np.all((cand >= self._lo) & (cand <= self._hi), axis=-1) & (self.model.decision_function(cand) >= 0.0)
        critic, span = self.certificate.critic, self.certificate.span
        r = np.abs(critic.reward(unit_coordinates(cand, self._lo, span))) if critic is not None else np.zeros(len(cand))
        better = valid[1:] & (r[1:] > r[0])
        pick = 1 + int(np.argmax(np.where(better, r[1:], -np.inf))) if better.any() else 0
        if not valid[pick]:
            return Selection(None, "none", float("nan"), float("nan"), float("nan"), len(cand))
        dist = float(np.linalg.norm(cand[pick, self.controls] - a[self.controls]))
        dec = float(self.model.decision_function(cand[pick: pick + 1])[0])
        rbar = float(-r[pick]) if critic is not None else float("nan")
        return Selection(cand[pick].copy(), "request" if pick == 0 else "paper", dist, dec, rbar, len(cand))
