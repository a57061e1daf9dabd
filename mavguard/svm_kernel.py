"""The SVM's decision factored over the split of an input into measured state and controls.

The RBF kernel factorizes, ``k(x, sv) = k_s(x_s, sv_s) k_c(x_c, sv_c)``, so the decisions of
``n_candidates`` control rows at each of ``n_states`` state rows cost ``(n_candidates + n_states)
x n_sv`` exponentials instead of their product. The state half (``dual_coef * k_s``) is computed
once per measured state (`JudgedStates`) and shared by a setpoint's check and its selection.
Decisions come in float64 (equal to the model's own up to rounding, `DEC_GUARD`) for a request
and for a confirmed pick, and in float32 for the search's many candidates (half the time and
memory; the pick is confirmed in float64). The large operations (the matmuls and exponentials)
are numpy; the small ones are compiled loops (`mavguard.loops`).

An SVM intersection (`mavguard.svm_model.SVMIntersection`, ours) is factored part by part
(`FactoredIntersection`): its decision is the least part's, and its state half is the parts'
halves stacked, so `JudgedStates` and the selector use either kernel alike. `factored_kernel`
builds the one the model's classifier needs.

An SVM that warps its inputs (`mavguard.svm_model.kumaraswamy_warp`, one map per input) factors
alike: the warp of an input's state and of its controls are apart. Its controls are mapped in
numpy, not in the compiled loops (which map them affinely): no vehicle's model warps today.
"""

from __future__ import annotations

import numpy as np

from . import loops
from .svm_model import SVMIntersection, kumaraswamy_warp

DEC_GUARD = 1e-9
"""What a factored decision must reach to count as valid: it rounds differently from the model's
decision (observed < 1e-12)."""


def _as_slice(index: np.ndarray):
    """A slice for contiguous indices (indexing by it is a view), else the index array."""
    if index.size and np.array_equal(index, np.arange(index[0], index[0] + index.size)):
        return slice(int(index[0]), int(index[0]) + index.size)
    return index


class FactoredKernel:
    """The decision function of ``svm`` (`SVMParams`) over inputs of ``box`` whose ``controls``
    (indices) a setpoint may change; the other dimensions, ``states``, are the measured state."""

    def __init__(self, svm, box, controls):
        self.controls = np.asarray(controls, np.int64)
        if self.controls.size == 0 or np.any(self.controls < 0) or np.any(self.controls >= box.dim):
            raise ValueError(f"controls {list(controls)} must index the {box.dim} input dimensions")
        self.states = np.setdiff1d(np.arange(box.dim), self.controls)
        self.state_index = _as_slice(self.states)
        """Indexes an input's measured state: a slice (a view) where the states are contiguous."""
        sv = np.asarray(svm.support_vectors, float)
        ks = np.asarray(svm.scale, float)
        if np.any(ks != 1.0):  # an ARD kernel: its coordinates are the unit ones times the scale
            sv = sv * ks
        self.ks_c, self.ks_s = ks[self.controls], ks[self.states]
        self.gamma = float(svm.gamma)
        self.dual_coef = np.asarray(svm.dual_coef, float)
        self.intercept = float(svm.intercept)
        self.control_factor = self.factor(sv[:, self.controls], self.gamma)
        self.state_factor = self.factor(sv[:, self.states], self.gamma)
        # the search's many candidates run in float32 (half the time and memory); the pick is
        # confirmed in float64 (`decisions64`), as is every request the fast path checks
        self.control_factor32 = self.control_factor.astype(np.float32)
        self.control_rows = np.ascontiguousarray(self.control_factor.T)  # (n_sv, n_c + 2): one support vector per row
        lo, hi = box.lo, box.hi
        span = hi - lo
        self.lo_c, self.hi_c, self.scale_c = lo[self.controls], hi[self.controls], 2.0 / span[self.controls]
        self.lo_s, self.hi_s, self.scale_s = lo[self.states], hi[self.states], 2.0 / span[self.states]
        # the controls' kernel coordinates, ``(a - klo) kscale - 1`` = unit * scale (the unit ones for scale 1)
        self.kscale_c = self.scale_c * self.ks_c
        self.klo_c = self.lo_c + (self.ks_c - 1.0) / self.kscale_c
        warp = None if svm.warp is None else np.asarray(svm.warp, float)
        self.warp_c, self.warp_s = (None, None) if warp is None else (warp[:, self.controls], warp[:, self.states])
        """The controls' and the states' warp exponents ``[p, q]`` (``None``: the SVM has no warp)."""

    @staticmethod
    def factor(sv, gamma) -> np.ndarray:
        """``B`` with ``[x, |x|^2, 1] @ B = -gamma |x - sv|^2`` for every support vector (one matmul,
        then clip and exp in place: a third of the passes over the ``n x n_sv`` array)."""
        g = gamma
        return np.vstack([2.0 * g * sv.T, np.full((1, len(sv)), -g), -g * (sv * sv).sum(1)[None, :]])

    @staticmethod
    def kernel(x, factor) -> np.ndarray:
        """``exp(-gamma |x - sv|^2)`` of each row of ``x`` (unit box) and each support vector."""
        n, d = x.shape
        xa = np.empty((n, d + 2), factor.dtype)
        xa[:, :d] = x
        xa[:, d] = (x * x).sum(1)
        xa[:, d + 1] = 1.0
        e = xa @ factor
        np.minimum(e, 0.0, out=e)  # -gamma |x - sv|^2 <= 0, against round-off
        return np.exp(e, out=e)

    def state_unit(self, x) -> np.ndarray:
        """Measured states (physical units) in the unit box, ``(x - lo) scale - 1`` with ``scale = 2 /
        span``, as the compiled loops map the controls (`loops._kernel_unit`, which says why it is not
        `box.unit_coordinates`)."""
        return (x - self.lo_s) * self.scale_s - 1.0

    def state_weights(self, states_unit) -> np.ndarray:
        """``dual_coef * k_s(state rows)``, ``(n_sv, n_rows)``: the state half of the decisions
        (the rows in the unit box; the model's warp and per-dimension scale are applied here)."""
        if self.warp_s is not None:
            states_unit = kumaraswamy_warp(states_unit, *self.warp_s)
        if np.any(self.ks_s != 1.0):
            states_unit = states_unit * self.ks_s
        return self.dual_coef[:, None] * self.kernel(states_unit, self.state_factor).T

    def decisions(self, controls_unit, states_unit) -> np.ndarray:
        """Decisions of every control row combined with every state row, ``(n_c, n_s)``, unit box
        (equal to the model's decision up to float64 rounding)."""
        kc = self.kernel(self._warped_c(np.asarray(controls_unit, float)) * self.ks_c, self.control_factor)
        return kc @ self.state_weights(np.asarray(states_unit, float)) + self.intercept

    def _warped_c(self, controls_unit) -> np.ndarray:
        return controls_unit if self.warp_c is None else kumaraswamy_warp(controls_unit, *self.warp_c)

    def _warped_kernel_c(self, rows) -> np.ndarray:
        """The controls of ``rows`` (physical units) as the warped kernel sees them, as `loops._kernel_unit`
        maps them to the unit box, then warped and scaled."""
        return self._warped_c((rows[:, self.controls] - self.lo_c) * self.scale_c - 1.0) * self.ks_c

    def decisions64(self, a, w) -> np.ndarray:
        """Float64 decisions of input ``a``'s controls (physical units) at each state row whose state
        half is ``w`` (`JudgedStates.weights`), ``(n_rows,)``."""
        if self.warp_c is not None:
            return self.kernel(self._warped_kernel_c(np.atleast_2d(a)), self.control_factor)[0] @ w + self.intercept
        return loops.dec_row64(a, self.controls, self.klo_c, self.kscale_c, self.control_rows, w, self.intercept)

    def search32(self, cand, w32) -> np.ndarray:
        """Float32 decisions, less the intercept, of every candidate row's controls (physical units)
        at each state row whose state half is ``w32``, ``(n_cand, n_rows)``."""
        if self.warp_c is not None:  # `kernel` in float32, the coordinates and their squares in float64 as the loops
            return self.kernel(self._warped_kernel_c(cand), self.control_factor32) @ w32
        e = loops.search_rows32(cand, self.controls, self.klo_c, self.kscale_c) @ self.control_factor32
        return np.exp(e, out=e) @ w32


class FactoredIntersection:
    """The decision function of an SVM intersection (`SVMIntersection`) factored as `FactoredKernel`
    factors one SVM, with its interface: one `FactoredKernel` per part (``parts``), each
    decision the least part's (ours, as the intersection is).

    The state half ``w`` is the parts' halves stacked along the support-vector axis, part after
    part (``rows[k]`` slices part ``k``'s), so `JudgedStates` holds it as it holds one SVM's.
    `search32` returns the decisions *with* each part's intercept (added in float32 before the
    minimum: the parts' intercepts differ), and ``intercept`` is 0.0, so a caller that adds
    ``intercept`` to `search32` (`loops.rank`) gets the decision either way."""

    intercept = 0.0
    """What to add to `search32` (its parts' intercepts are in it already)."""

    def __init__(self, svm: SVMIntersection, box, controls):
        self.parts = [FactoredKernel(part, box, controls) for part in svm.parts]
        first = self.parts[0]
        # the same box and controls for every part: the same split and the same unit coordinates
        self.controls, self.states, self.state_index = first.controls, first.states, first.state_index
        self.lo_c, self.hi_c, self.scale_c = first.lo_c, first.hi_c, first.scale_c
        self.lo_s, self.hi_s, self.scale_s = first.lo_s, first.hi_s, first.scale_s
        ends = np.cumsum([0] + [p.dual_coef.size for p in self.parts])
        self.rows = [slice(int(b), int(e)) for b, e in zip(ends[:-1], ends[1:])]
        """Part ``k``'s rows of the stacked state half."""
        self._intercepts32 = [np.float32(p.intercept) for p in self.parts]

    def state_unit(self, x) -> np.ndarray:
        """`FactoredKernel.state_unit` (the parts share the box)."""
        return self.parts[0].state_unit(x)

    def state_weights(self, states_unit) -> np.ndarray:
        """Every part's `FactoredKernel.state_weights`, stacked, ``(sum of n_sv, n_rows)``."""
        return np.vstack([p.state_weights(states_unit) for p in self.parts])

    def decisions(self, controls_unit, states_unit) -> np.ndarray:
        """The least part's `FactoredKernel.decisions`, ``(n_c, n_s)``."""
        return np.min([p.decisions(controls_unit, states_unit) for p in self.parts], axis=0)

    def decisions64(self, a, w) -> np.ndarray:
        """The least part's `FactoredKernel.decisions64`, each on its rows of the stacked ``w``."""
        out = self.parts[0].decisions64(a, w[self.rows[0]])
        for p, rows in zip(self.parts[1:], self.rows[1:]):
            np.minimum(out, p.decisions64(a, w[rows]), out=out)
        return out

    def search32(self, cand, w32) -> np.ndarray:
        """Float32 decisions *with* the intercepts (the least part's `FactoredKernel.search32` plus
        its intercept), ``(n_cand, n_rows)``; add ``intercept`` (0.0) as to one SVM's."""
        out = self.parts[0].search32(cand, w32[self.rows[0]])
        out += self._intercepts32[0]
        for p, rows, b in zip(self.parts[1:], self.rows[1:], self._intercepts32[1:]):
            dec = p.search32(cand, w32[rows])
            dec += b
            np.minimum(out, dec, out=out)
        return out


def factored_kernel(svm, box, controls):
    """The factored decision function of a model's classifier: `FactoredKernel` for one SVM
    (`SVMParams`, exactly as ever), `FactoredIntersection` for an `SVMIntersection`."""
    if isinstance(svm, SVMIntersection):
        return FactoredIntersection(svm, box, controls)
    return FactoredKernel(svm, box, controls)


class JudgedStates:
    """The states an input at a measured state is judged at, and the kernel's state half there.

    For measured ``state``: the state itself (row 0), the state moved ``+-sigma_state`` along each
    measured axis, and ``perturbations`` random ones ``N(0, sigma_state)`` (seeded by ``seed``,
    drawn once per measured state). Kept for the latest state: a setpoint's check and its
    selection share it, and the selector's ``prepare`` computes it when the ATTITUDE comes.
    """

    def __init__(self, kernel: FactoredKernel | FactoredIntersection, sigma_state: float, perturbations: int,
                 seed: int):
        self.kernel, self.sigma_state, self.perturbations = kernel, sigma_state, perturbations
        n_s = kernel.states.size
        self._cross = None if sigma_state <= 0 or n_s == 0 else sigma_state * np.vstack([np.eye(n_s), -np.eye(n_s)])
        self._rng = np.random.default_rng(seed)
        self._key: bytes | None = None
        self.rows: np.ndarray | None = None
        """The latest state's rows (physical units), ``(n_rows, n_states)``."""
        self.w: np.ndarray | None = None
        """Their state half in float64, ``(n_sv, n_rows)``, one support vector per row."""
        self.w32: np.ndarray | None = None
        """The same in float32, for `FactoredKernel.search32`."""
        self.w0: np.ndarray | None = None
        """Column 0 of ``w`` (the measured state), ``(n_sv, 1)``: a decision there alone costs
        the exponentials of ``w``'s and a thirteenth of its products (the same sums, in the same order)."""

    def weights(self, state) -> np.ndarray:
        """The float64 state half ``w`` at measured ``state``, computed if it is a new one."""
        state = np.asarray(state, float)
        key = state.tobytes()
        if key != self._key:
            rows = [state[None, :]]
            if self._cross is not None:
                rows.append(state + self._cross)
            if self.perturbations and self.sigma_state > 0:
                rows.append(state + self._rng.normal(0.0, self.sigma_state, size=(self.perturbations, state.size)))
            self.rows = np.vstack(rows)
            w = self.kernel.state_weights(self.kernel.state_unit(self.rows))
            self.w32 = w.astype(np.float32)  # the search's BLAS call (its layout fixes its rounding)
            self.w = np.ascontiguousarray(w)  # one support vector per row, for `loops.dec_row64`
            self.w0 = np.ascontiguousarray(w[:, :1])  # the measured state's column alone
            self._key = key
        return self.w
