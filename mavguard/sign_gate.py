"""The sign gate: a Gaussian process per QoI on the training runs, which the certificate also asks
(issue 11).

Theorem 2 trusts the SVM's side where the critic's distance to the boundary clears one error
bound ``b``. That bound is measured at the runs; far from every run the critic can be wrong by more
than it. On disjoint4 (``prod(a) > 2`` in ``[-3, 3]^4``, whose valid orthants meet the invalid ones
in thin walls near the box's corners) the default sampler's certificate let 6 of 200,000 uniform
inputs through that are truly invalid (akmcs_cover@300, seeds 0-9): there its critic put them 1.7-3.6
from the boundary, the truth 0.05-0.8 on the invalid side, and the SVM (fitted to a GP's labels,
agreeing with it on 99.7 % of the box) rounded the wall off. The QoI critic of `make demo`'s
sampler did the same once on the quadrotor (sac@300 seed 5, at pitch -0.98 and yaw rate 3.8).

A Gaussian process knows where it has not been: its posterior standard deviation grows away from
the runs. The gate ships one per QoI (``training.classifier.qoi_gp``'s ``gp`` source: constant *
ARD RBF + white, each run's noise known, hyper-parameters by maximum likelihood) and certifies an
input only where every limit's margin is valid by ``k`` posterior standard deviations:
``m_i(mu) - k s_i >= 0``, with ``s_i`` the QoI's sd over the limit's scale. AK-MCS stops sampling
at ``U = |mu| / sigma >= 2`` (Echard, Gayton & Lemaire 2011); a certificate refuses rather than
samples, and 2 was not strict enough for it (`SIGN_GATE_K`). Measured before it shipped, at
k = 2 (the Table 1 daemon row's 20,000 uniform inputs per fit): disjoint4 akmcs_cover seeds 3, 4, 7
certified 1, 1, 4 truly invalid and 0, 0, 0 with the gate, at the cost of 0, 0 and 2 of 2,411 /
2,166 / 2,346 truly valid certified; the quadrotor sac seed 5 1 and 0, at no cost (5,225 of
5,225). It does not see what the runs give no hint of: nonconvex akmcs_cover@150 seed 5's 17 (a
sliver under a tan pole with no run near, where the GP too is sure) stay, 15 at k = 4.

Only the certificate asks the gate; the SVM still decides the side and the critic the distance,
except where the gate is sure by ``sure_k`` sd (`SIGN_GATE_SURE_K`): there the critic's error bound
is not asked of the request, which is then certified by the SVM and the processes alone.
The gate needs numpy only: ``mu = k(x, X) alpha`` and ``var = c + w - |V k(x, X)|^2`` with
``V = L^-1`` of the training covariance's Cholesky factor, as scikit-learn's ``predict`` computes
them (``tests/test_sign_gate.py`` checks the two agree).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .envelope import Envelope

SIGN_GATE_K = 4.0
"""Posterior standard deviations a margin must clear. Ours: AK-MCS's ``U >= 2`` is where a sampler
may stop asking, not where a certificate may vouch. On the Table 1 daemon row's 20,000 uniform
inputs per fit (akmcs_cover, seeds 0-9; truly invalid certified / inputs certified, summed), k = 2,
3, 4: bar10@300 11 / 10,480, 4 / 9,790, 0 / 8,110; nonconvex@150 17 / 20,364, 17 / 19,781, 15 /
18,531 (seed 5's sliver under a tan pole, which no k sees); bar2@100 0 / 71,857, 0 / 71,273, 0 /
66,870 (seeds 2, 5 and 8 lose 15-21 % of theirs); disjoint4@300 0 / 24,451 to 24,440; multimodal@150
and the quadrotor@300 (akmcs_cover and sac) within 0.1 %. The share of truly valid Table 1 candidates
forwarded unchanged: bar10 0.094 -> 0.073, bar2 0.786 -> 0.731, nonconvex 0.233 -> 0.215, the rest
as at k = 2 (`make demo`'s model 0.802 at each k). Chosen on those seeds; on bar10 seeds 10-19,
looked at after, k = 2, 3, 4 certified 22, 3 and 1 truly invalid (none sound) at 15,176, 13,325 and
9,751 inputs. A refused setpoint is replaced by a certified one, and shows in the counters; a
certified invalid one flies unseen. ``mavguard-train fit --sign-gate-k`` sets another."""
SIGN_GATE_SURE_K = 10.0
"""Posterior standard deviations at which the certificate no longer asks the critic's error bound
(`SignGate.sure_k`; `mavguard.selector.Selector.check`). Ours: Theorem 2's bound ``b`` is one
number for the whole box, the critic's largest held-out overestimate near the boundary; where every
QoI's process is sure by far more than the gate asks, that bound only refuses safe inputs (55 of
the 374 truly valid Table 1 candidates of `make demo`'s model, at 0.082). It is not idle everywhere.
Of 200,000 uniform inputs per fit, those the SVM calls valid and the gate at k = 4 is sure of but
the truth puts on the invalid side (the bound, the path and the state perturbations not asked):
nonconvex@150, akmcs_cover seeds 0-9, 642 (148, 301, 133 and 54 on seeds 1, 5, 7 and 9), in the
slivers under the tan poles that no run reaches, where the process is sure of the wrong side by up
to 8.04 sd (seed 1; 5.9-7.7 on 5, 7 and 9) and the critic's bound (0.42-1.26) is what refuses
them; at 10 sd none. bar2, multimodal and `make demo`'s model: none at 4. What 10 gives back, of
the truly valid inputs the bound refused: multimodal 28,000-40,000 of 39,000-49,000 a fit, the
demo's model 4,246 of 9,083, bar2 none of 0-7,386 (its 100 runs leave the gate less sure).
Chosen on those seeds. On nonconvex seeds 10-19, looked at after: at most 6.99 sd, none at 8 or
more. The bench's Table 1 daemon row with it is in the README (issue 11)."""
KERNEL = "constant * RBF + white"
"""The only kernel a gate holds (the file names it, so that another is refused, not misread)."""


@dataclass
class QoIProcess:
    """One QoI's Gaussian process in the unit box, standardized: ``q = y_mean + y_sd * g(x)`` with
    ``g`` the posterior of ``constant * RBF(length_scale) + white``."""

    constant: float
    length_scale: np.ndarray
    white: float
    alpha: np.ndarray
    """``K^-1 y`` of the standardized runs, ``(n,)``."""
    whiten: np.ndarray
    """``L^-1``, ``(n, n)`` lower triangular: ``K = L L^T`` with the runs' noise on its diagonal."""
    y_mean: float
    y_sd: float

    def __post_init__(self):
        self.length_scale = np.asarray(self.length_scale, float).reshape(-1)
        self.alpha = np.asarray(self.alpha, float).reshape(-1)
        self.whiten = np.asarray(self.whiten, float)


@dataclass
class SignGate:
    """Is every limit's margin valid by ``k`` posterior standard deviations? (module docstring)

    ``inputs``: the runs the processes were conditioned on, unit coordinates ``(n, dim)``, shared by
    every QoI's process (one per QoI of ``envelope``, in its order)."""

    inputs: np.ndarray
    processes: list
    k: float = SIGN_GATE_K
    envelope: Envelope | None = None
    """The limits the margins are taken against (set by `mavguard.model.EnvelopeModel`)."""
    sure_k: float | None = None
    """Where every margin clears this many sd the certificate does not ask the critic's error bound
    (`SIGN_GATE_SURE_K`); ``None`` (files written before it, ``--sign-gate-sure-k 0``): it always does."""

    def __post_init__(self):
        self.inputs = np.ascontiguousarray(self.inputs, float)
        n = len(self.inputs)
        for j, p in enumerate(self.processes):
            if p.alpha.shape != (n,) or p.whiten.shape != (n, n) or p.length_scale.shape not in ((1,), (self.inputs.shape[1],)):
                raise ValueError(f"sign gate process {j}: alpha {p.alpha.shape}, whiten {p.whiten.shape}, length scale "
                                 f"{p.length_scale.shape} do not fit {n} runs of {self.inputs.shape[1]} inputs")
        if not self.k >= 0.0:
            raise ValueError(f"the sign gate's k must be >= 0, got {self.k}")
        if self.sure_k is not None and not self.sure_k >= self.k:
            raise ValueError(f"the sign gate's sure_k must be at least its k ({self.k}), got {self.sure_k}")
        # every QoI's process at once (the daemon asks one input at a time: few numpy calls, not few flops)
        ps = self.processes
        self._ls = np.stack([np.broadcast_to(p.length_scale, self.inputs.shape[1]) for p in ps])  # (q, dim)
        self._scaled = self.inputs[None, :, :] / self._ls[:, None, :]  # (q, runs, dim)
        self._sq = np.einsum("qnd,qnd->qn", self._scaled, self._scaled)
        self._c, self._w = (np.array([getattr(p, f) for p in ps], float) for f in ("constant", "white"))
        self._alpha = np.stack([p.alpha for p in ps])  # (q, runs)
        self._whiten_t = np.ascontiguousarray(np.stack([p.whiten.T for p in ps]))  # (q, runs, runs)
        for j, p in enumerate(ps):  # one copy of the largest arrays: each process reads its own from the stack
            p.whiten = self._whiten_t[j].T
        self._y_mean, self._y_sd = (np.array([getattr(p, f) for p in ps], float) for f in ("y_mean", "y_sd"))

    def posterior(self, x_unit) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and standard deviation of every QoI at unit inputs, each ``(n, n_qoi)``."""
        xs = np.atleast_2d(np.asarray(x_unit, float))[None, :, :] / self._ls[:, None, :]  # (q, n, dim)
        d2 = np.einsum("qmd,qmd->qm", xs, xs)[:, :, None] + self._sq[:, None, :] - 2.0 * xs @ self._scaled.transpose(0, 2, 1)
        kx = self._c[:, None, None] * np.exp(-0.5 * np.maximum(d2, 0.0))  # (q, n, runs)
        v = kx @ self._whiten_t
        var = np.maximum(self._c[:, None] + self._w[:, None] - np.einsum("qmn,qmn->qm", v, v), 0.0)
        mu = self._y_mean[:, None] + self._y_sd[:, None] * np.einsum("qmn,qn->qm", kx, self._alpha)
        return mu.T, (self._y_sd[:, None] * np.sqrt(var)).T

    def margins(self, x_unit) -> tuple[np.ndarray, np.ndarray]:
        """Every limit's margin at the posterior mean and its sd in the margin's units, each ``(n, limits)``."""
        env = self.envelope
        if env is None:
            raise ValueError("a sign gate needs the envelope's limits (EnvelopeModel sets them)")
        mu, sd = self.posterior(x_unit)
        return env.margins(mu), sd[:, env._idx] / env._scale

    def sure_valid(self, x_unit, k: float | None = None) -> np.ndarray:
        """Per row: every limit's margin at the posterior mean clears ``k`` (default: the gate's) of its
        sd (bool ``(n,)``)."""
        margin, sd = self.margins(x_unit)
        return np.all(margin - (self.k if k is None else k) * sd >= 0.0, axis=1)

    def sureness(self, x_unit) -> tuple[bool, bool]:
        """For one input: is it sure by ``k``, and by ``sure_k`` (False without one)? One posterior."""
        margin, sd = self.margins(x_unit)
        sure = bool(np.all(margin - self.k * sd >= 0.0))
        return sure, bool(sure and self.sure_k is not None and np.all(margin - self.sure_k * sd >= 0.0))

    # ------------------------------------------------------------------ the model file's part
    def to_parts(self) -> tuple[dict, dict]:
        """``(header, arrays)`` for the model file (`mavguard.model.EnvelopeModel.to_parts`)."""
        arrays = {"gate.inputs": self.inputs}
        parts = []
        for j, p in enumerate(self.processes):
            arrays[f"gate.{j}.alpha"] = p.alpha
            arrays[f"gate.{j}.whiten"] = p.whiten
            arrays[f"gate.{j}.length_scale"] = p.length_scale
            parts.append({"constant": float(p.constant), "white": float(p.white), "y_mean": float(p.y_mean),
                          "y_sd": float(p.y_sd)})
        header = {"k": float(self.k), "kernel": KERNEL, "processes": parts}
        if self.sure_k is not None:  # an older mavguard ignores it, and asks the bound everywhere: stricter
            header["sure_k"] = float(self.sure_k)
        return header, arrays

    @classmethod
    def from_parts(cls, header: dict, arrays: dict) -> "SignGate":
        if header.get("kernel") != KERNEL:
            raise ValueError(f"a sign gate of kernel {header.get('kernel')!r}; this mavguard evaluates {KERNEL!r} only")
        procs = [QoIProcess(h["constant"], arrays[f"gate.{j}.length_scale"], h["white"], arrays[f"gate.{j}.alpha"],
                            arrays[f"gate.{j}.whiten"], h["y_mean"], h["y_sd"]) for j, h in enumerate(header["processes"])]
        sure_k = header.get("sure_k")
        return cls(arrays["gate.inputs"], procs, float(header["k"]), sure_k=None if sure_k is None else float(sure_k))
