"""The path certificate: does the critic show that the truth did not cross the boundary on the way
from the anchor to an input? (Point 3 of `mavguard.selector`'s certificate.)

If the truth crossed the boundary on the way from a valid point to ``a``, the SVM that calls ``a``
valid is wrong there (far from the boundary, where Theorem 2 at the single point ``a`` cannot catch
it). The anchor is the fallback input (zero rates), valid by construction. The segment anchor →
``a`` in the controllable dimensions is checked at ``path_points + 1`` points ``s_0 .. s_k``, and
soundly in between: if ``f_hat`` changes at most at rate ``L`` per unit of the controls
(``margin_lipschitz``, `estimate_lipschitz`) and the critic errs by at most ``b``,
``|f| >= |rbar_i| - b`` at each point, and a zero between two points ``h`` apart needs
``|f_i| + |f_(i+1)| <= L h``. So the path clears the bound when every pair of neighbours has
``(|rbar_i| + |rbar_(i+1)|) / 2 - L h / 2 >= b`` (the pair rule, `loops.pair`), and ``|rbar| >= b``
at ``a`` itself. ``path_points = 0`` is Theorem 2 at ``a`` alone. The argument holds for any path
from a valid point; a replacement the selector picks may be joined to the request's own
certified segment instead (`PathMinima.walk`). (Before this rule a fixed 8-point grid let a
replacement through whose segment crossed ``|phi_dot| = 2.5`` between two points, once the
critic's bound came down to 0.11.)
"""

from __future__ import annotations

import numpy as np

from . import loops

_NO_VALUES = np.empty(0)  # typed empties for the loops
_NO_ROWS = np.empty(0, np.int64)


def estimate_lipschitz(model, controls=(3, 4, 5), n: int = 2000, step: float = 0.02, safety: float = 1.25,
                       seed: int = 0) -> float:
    """``L`` of the pair rule, from the critic: the largest norm of the gradient of ``|rbar|`` in
    the controls (central differences of ``step`` in physical units) over ``n`` seeded uniform
    inputs in the box, times ``safety`` for what the sample missed. The critic's slope stands in
    for the truth's (the QoI critic's is the known limits' over smooth QoIs)."""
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


class PathCertificate:
    """The pair rule along segments from ``anchor`` (the controls' values of the fallback input) for
    ``critic`` (``None``: nothing to check, every path clears) on inputs of ``box``.

    ``controls`` index the dimensions a segment moves; ``line_candidates`` is how many points the
    selector puts on a request's segment (`PathMinima` reads their paths off it). ``gate``: the
    model's sign gate (`mavguard.sign_gate`), asked at an input, not along its path, once the rest
    of the certificate holds (`gate_passes`; the costliest part: a kernel row and a triangular
    product per QoI). ``None``: files without one.
    """

    def __init__(self, critic, box, controls, anchor, path_points: int, line_candidates: int, lipschitz: float,
                 gate=None):
        self.critic, self.gate = critic, gate
        self.controls = np.asarray(controls, np.int64)
        self.anchor = np.asarray(anchor, float)
        self.path_points, self.line_candidates, self.lipschitz = path_points, line_candidates, lipschitz
        self.lo = box.lo
        self.span = box.hi - self.lo
        k, n_line = path_points, line_candidates
        self.path_s = np.arange(k + 1, dtype=float) / max(k, 1)
        """Where the points sit on a segment: 0 (the anchor) .. 1 (the input)."""
        # line candidate j = request + t_j (anchor - request), t_j = j / (n_line + 1), sits at s = 1 - t_j
        # of the request's segment: its path is the segment's grid up to the last point before it
        self.line_last = (np.searchsorted(np.arange(k + 1) / max(k, 1), 1.0 - np.arange(n_line + 1) / (n_line + 1),
                                          side="right") - 1).astype(np.int64)
        self._path_key: bytes | None = None
        self._path: np.ndarray | None = None

    def gate_passes(self, a) -> bool:
        """The sign gate is sure the physical input ``a`` (one row) is valid; True without a gate."""
        return self.gate is None or bool(self.gate.sure_valid(loops.to_unit(a[None, :], self.lo, self.span))[0])

    @property
    def gate_waives(self) -> bool:
        """Whether the gate can stand in for the critic's error bound: it has a ``sure_k`` (`certifies`)."""
        return self.gate is not None and self.gate.sure_k is not None

    def very_sure_of(self, cand, *orders) -> list:
        """Each index array of ``orders`` into the rows ``cand`` cut to the rows the gate is sure of by
        its ``sure_k`` (none without one), the gate evaluated once for every row."""
        if not self.gate_waives:
            return [o[:0] for o in orders]
        very = self.gate.sure_valid(loops.to_unit(cand, self.lo, self.span), self.gate.sure_k)
        return [o[very[o]] for o in orders]

    def certifies(self, a, value: float, bound: float) -> bool:
        """Whether input ``a``, whose path clears ``value`` (`path_min`), is certified against
        ``bound``: ``value >= bound`` and the gate sure of it, or ``value >= 0`` and the gate sure by
        its ``sure_k`` (the bound not asked). The gate, the costliest part, only where it can decide."""
        strict = value >= bound
        if not (strict or (self.gate_waives and value >= 0.0)):
            return False
        if self.gate is None:
            return True  # strict: without a gate nothing stands in for the bound
        sure, very = self.gate.sureness(loops.to_unit(a[None, :], self.lo, self.span))  # one posterior for both
        return sure and (strict or very)

    def rbar_unit(self, x_unit) -> np.ndarray:
        """The critic's ``rbar`` at inputs in the unit box."""
        return self.critic.reward(x_unit)

    def seg_len(self, a) -> np.ndarray:
        """Length of each row's segment anchor → row in the controls (physical units)."""
        return loops.seg_len(a, self.controls, self.anchor)

    def segment_points(self, a) -> np.ndarray:
        """The ``path_points + 1`` points (unit box) of each segment anchor → row of ``a``, the row
        itself last (``path_points = 0``: the row alone), ``(n (k + 1), dim)``."""
        if self.path_points == 0:
            return loops.to_unit(a, self.lo, self.span)
        return loops.segments_unit(a, len(a), self.controls, self.anchor, self.path_s, self.lo, self.span, _NO_ROWS)

    def path_rbar(self, a) -> np.ndarray:
        """``rbar`` along each segment anchor → row of ``a``, ``(n, k + 1)``, in one critic evaluation."""
        return self.rbar_unit(self.segment_points(a)).reshape(a.shape[0], self.path_points + 1)

    def path_min(self, a) -> np.ndarray:
        """What the segment anchor → each row of ``a`` clears, ``(n,)``: the smallest pair value and
        ``|rbar|`` at the row (inf without a critic)."""
        a = np.ascontiguousarray(np.atleast_2d(np.asarray(a, float)))
        if self.critic is None:
            return np.full(a.shape[0], np.inf)
        return loops.path_value(self.path_rbar(a), self.seg_len(a), self.lipschitz)

    def request_path(self, a) -> np.ndarray:
        """`path_rbar` of one input (contiguous float64), kept for the latest one (its selection
        walks it again)."""
        key = a.tobytes()
        if self._path_key != key:
            self._path, self._path_key = self.path_rbar(a[None, :])[0], key
        return self._path

    def request_value(self, a) -> tuple[float, float]:
        """The signed ``rbar`` at one input and what its segment clears (`path_min`), from `request_path`."""
        path = self.request_path(a)
        return float(path[-1]), float(loops.path_value(path[None, :], self.seg_len(a[None, :]), self.lipschitz)[0])

    def has_path(self, a) -> bool:
        """Whether `request_path` of ``a`` is the one kept."""
        return self._path_key == a.tobytes()


class PathMinima:
    """``path_min`` of the minimax candidates ``cand`` (row 0 the request, then ``line_candidates``
    points on its segment, then the perturbed ones), computed as the search needs it, in few
    critic calls, against ``bound``.

    One critic call covers the request's own segment (``path_points + 1`` points from the anchor)
    and the end points of the candidates ``first`` (the first search's robust ones; a second
    search, over the rest, evaluates theirs when it starts): a critic call costs more than its
    points do (evaluating 16 first and the rest when needed took a second call in 12 % of
    decisions). The line candidates lie on the request's segment, so their paths are its
    sub-segments: the pair rule over its grid up to the last point before them, then the pair
    (that point, their end point), at most the request's spacing apart. A candidate whose end point
    is below the bound fails. Only the perturbed candidates that pass their end point need a path
    of their own (`walk`: joined to the request's certified segment, one critic call for all of
    them, at most ``budget``), so a decision costs a bounded number of critic points.
    """

    def __init__(self, cert: PathCertificate, cand: np.ndarray, first: np.ndarray, bound: float, budget: int):
        self.cert, self.cand, self.bound, self.budget = cert, cand, bound, budget
        # the smallest |rbar| on each path so far and the signed rbar at each candidate (NaN: end
        # not evaluated), and whether its end clears the bound but its own path is not walked yet
        self.value, self.ends, self.pending = loops.search_state(len(cand))
        self.grid = self.running = _NO_VALUES  # path_points = 0: Theorem 2 at the point alone
        self.m_star, self.seg = 0, 0.0
        if cert.critic is None:
            self.value[:] = np.inf
            return
        k = cert.path_points
        if k == 0:
            return
        if cert.has_path(cand[0]) or first.size == 0:
            grid, ends = cert.request_path(cand[0]), None
        else:  # one critic call: the request's segment s = 0 (the anchor) .. 1 (the request), then the first ends
            r = cert.rbar_unit(loops.segments_unit(cand, 1, cert.controls, cert.anchor, cert.path_s, cert.lo, cert.span,
                                                   first))
            grid, ends = r[: k + 1], r[k + 1:]
        self.ends[0] = grid[-1]
        self.grid = np.abs(grid)
        # the pair rule along the request's segment, cumulative; certified up to grid point m_star
        self.running, self.m_star, self.value[0], self.seg = loops.segment_running(
            self.grid, cand[0], cert.controls, cert.anchor, cert.lipschitz, self.bound)
        if ends is not None:
            self._set_ends(first, ends)

    def settle(self, order: np.ndarray, start: int) -> None:
        """Evaluate the end points of the candidates in ``order[start:]`` not evaluated yet (one critic call)."""
        idx = loops.unevaluated(order, start, self.value)
        if idx.size:
            cert = self.cert
            self._set_ends(idx, cert.rbar_unit(loops.pick_rows_unit(self.cand, idx, cert.lo, cert.span)))

    def _set_ends(self, idx, ends) -> None:
        cert = self.cert
        loops.set_ends(idx, ends, self.value, self.ends, self.pending, self.grid, self.running, self.seg,
                       cert.line_candidates, cert.line_last, cert.lipschitz, self.bound)

    def rbar_at(self, i: int) -> float:
        """The critic's signed estimate at candidate ``i`` (NaN without a critic)."""
        return float(self.ends[i])

    def walk(self, order: np.ndarray, start: int) -> None:
        """Certify the pending candidates of ``order[start:]`` (the first ``budget`` of them, in one
        critic call; the rest count as uncertified) by a path of their own.

        Ours: the path need not be the straight segment from the anchor. Any path from a valid
        point along which the pair rule holds shows the truth did not cross the boundary, and the
        request's segment is certified up to its grid point ``m*`` (every pair before it passes).
        So a perturbed candidate ``c`` (near the request, beyond ``m*`` on its segment) is joined
        there: anchor -> ``g_m*`` along the request's segment (already evaluated), then the short
        segment ``g_m* -> c`` at about the request's spacing. That costs a few critic points per
        candidate where the straight segment costs ``path_points``, and its allowance ``L h / 2``
        is smaller, so candidates nearer the boundary are certified too."""
        cert = self.cert
        todo, pts, length, kk = loops.walk_points(order, start, self.pending, self.value, self.budget, self.cand,
                                                  cert.controls, cert.anchor, self.m_star, cert.path_points,
                                                  self.seg, cert.lo, cert.span)
        if todo.size == 0:
            return
        self.budget -= todo.size
        inner = cert.rbar_unit(pts) if len(pts) else _NO_VALUES
        loops.walk_finish(todo, inner, length, kk, self.ends, self.value, self.grid, self.running, self.m_star,
                          cert.lipschitz)
