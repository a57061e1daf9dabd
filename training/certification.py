"""The certification bound a model file carries: the critic's held-out error measured near the
boundary, where Theorem 2's certificate is decided (issue 11).

Whatever this bound, it is measured at the runs. Far from every run the critic can be wrong by more
(disjoint4's thin walls near the box's corners); the model's sign gate (`mavguard.sign_gate`), a
Gaussian process per QoI that the certificate also asks, refuses what the runs do not settle.

Theorem 2 trusts the SVM's side of an input where ``|rbar| >= b``; it can only fail where the truth
crosses the boundary, so ``b`` must cover the critic's error *there*. The whole-range rule
(``mean_err + 4 sigma_err`` over every run, `mavguard.setpoint_filter.error_bound_of`) mixes in the
runs far from the boundary, where an adaptive sampler runs at up to 5 eps_ref and a critic errs the
most, and was up to ten times the critic's overestimate near the boundary (bar2 sac@100 seed 0: 0.62
against 0.058). `certification_bound` takes only the runs nearest the boundary.

What it claims (split conformal): let ``s_i = |rbar_i| - |r_i|`` be the K-fold held-out
overestimates of the distance to the boundary at the ``n`` calibration runs (each run's critic
fitted without it, against its observed reward). Only an overestimate can certify an input on the
wrong side (Theorem 2: the truth is at ``|f| = 0`` while ``|rbar| >= b``); an underestimate only
refuses a safe one, so it does not count. The bound is the largest ``s_i``: at one more run drawn
like them, the held-out critic overstates the distance by no more than that with probability at
least ``n / (n + 1)`` (0.976 with the 40 runs a quadrotor fit has; exchangeability, Vovk et al.;
Angelopoulos & Bates 2021, Sec. 1). The 0.95 quantile instead let 2 truly invalid inputs of
20,000 through on the quadrotor sac@300 seed 1 (in the corner at pitch -0.95, yaw rate 3.8, where
its critic overstates by 0.10-0.12); the largest refuses them. Where ours differs from the textbook:

- the shipped critic is fitted on all runs, the scores come from the fold critics (cross-conformal,
  as in Barber et al.'s CV+: the fold critics see fewer runs, so their errors tend to be larger);
- the calibration runs are those the sampler chose nearest the boundary, not uniform inputs on it:
  the claim is for inputs distributed like them, not for every corner of the box;
- ``r_i`` is observed with noise (the run's tolerance, at most eps_ref here); near ``f = 0`` the
  noise makes ``|r_i|`` larger on average than ``|f_i|``, so ``s_i`` can understate the overestimate
  by about the noise. Safety is therefore checked against the truth, not claimed from the quantile
  alone (the Table 1 daemon row's ``certified_uniform``).

Calibration runs: the runs at or below eps_ref that have a held-out estimate; of those, every run
with ``|r| < band``, and at least the ``min_runs`` of smallest ``|r|`` (the band widens to hold
them, up to ``band_max``). No bound is written -- the daemon keeps the whole-range rule -- when

- fewer than ``min_runs`` runs at or below eps_ref are within ``band_max`` of the boundary. eq. 12 lowers a run's tolerance only where
  the critic believes the boundary is, so low-tolerance runs are the evidence that the sampler
  found it; runs at up to 5 eps_ref are observed with up to five times the noise. Where sac has few
  (multimodal, disjoint4, nonconvex at their budgets), the critic errs far more at inputs no run is
  near than at the runs: a bound from all runs let 8-107 truly invalid inputs of 20,000 through;
- the model has no sign gate (`mavguard-train fit --no-sign-gate`) and the classifier's held-out
  stand-in gets a run at or below eps_ref wrong where the held-out critic says it is farther from
  the boundary than the 0.95 quantile of the overestimates: Theorem 2 presumes the classifier right
  wherever the critic vouches, and there it is not (bar10 and two of three bar2 seeds; on bar10 a
  lower bound let 41 invalid inputs through where the whole-range one let 8). With a gate (the
  default) the bound is raised to the largest held-out ``|rbar|`` at such a run instead, so that
  the certificate vouches at none of them (below).

Measured on seeds 0-2 of the six problems when this module was added (issue 11): it lowers the
bound on the quadrotor (0.109-0.275 to 0.069-0.096) and leaves the others their old bound (bar2 seed
1 gets the field, at its old 0.199).

akmcs_cover's quadrotor fits, with its loosest run at 5 eps_ref, got no field (seeds 0-5; issue
11): two thirds of their runs are at eps_ref, 172-183 of them within 0.1 of the boundary, where a
third of the observed labels are wrong against the truth, so the classifier's stand-in is "wrong"
where the critic vouches and the second rule withheld the field (with the sign gate the bound is
raised instead, below). Tried and not kept, since each certified more truly invalid inputs than
this rule on some fit (of 20,000 uniform inputs, the Table 1 daemon row):

- believing only the labels at eps_ref that noise flips with P <= 0.025 (`training.svm.label_flip_prob`):
  akmcs_cover seeds 0, 2, 3, 4 got the field (valid_unchanged 0.61-0.66 to 0.71-0.77 for seeds 2
  and 4 at the largest score; seed 0's largest, 0.174, is above its whole-range 0.146), but bar2
  sac@100 seed 8 then certified 12 invalid inputs (0 here) and seed 5 4 (1 here): on bar2 the
  largest near-boundary score (0.068-0.070) is below the truth's overestimate (0.11-0.15), and the
  rule's label-noise "errors" were what withheld it. Believing sure labels at any tolerance also
  failed: three runs at 4.5-5 eps_ref with P <= 0.02 had the wrong label against the truth (the
  binding limit's noise with the observed ``|y|`` understates a loose run's);
- the ``ceil((n + 1) 40/41)``-th smallest score instead of the largest (the same coverage claim as a
  40-run fit at any ``n``): akmcs_cover seed 4 certified 1 invalid input at 0.084 (0 at its largest,
  0.099), bar10 akmcs_cover seed 0 64 (22 at the largest);
- letting runs above eps_ref join with their score raised by 2 noise sd of their margin: they are
  mostly at 5 eps_ref, and the bound went to 0.59-0.65 (akmcs_cover seeds 0-2), above the whole-range one.

Where the second rule withheld the field, the daemon's whole-range bound was what left Table 1's
candidates without a target (akmcs_cover seeds 0-9: every nonconvex and multimodal fit and 9 of 10
bar2 fits lost the field to it; nonconvex's bound was then 0.38-2.92, and at 2.0 or more hardly any
input clears it). With a sign gate the bound is instead raised to ``max(largest score,
misclassified_rbar)``, so that the certificate vouches at no run where the classifier was seen
wrong, and the gate refuses what no run settles. Tried first without the gate, it let 87 truly
invalid inputs of nonconvex's 200,000 through against 17 (seeds 2, 3, 4 and 6: 16, 49, 7 and 1,
where the whole-range bound passed none; targets misclassified up to 1.6 %). They lie in a sliver,
a1 8.3-9.8 at a2 ≈ 5.0, below the valid band under the tan pole: no run is there, and the SVM and
the critic both put it on the valid side, 1.0-1.2 from the boundary (the truth: 0.3-0.45 on the
invalid side). Where both learned from the same missing runs, no statistic of the runs can see
their shared mistake; the gate, asked to be sure by 4 posterior sd, refuses that sliver. With it
(akmcs_cover seeds 0-9, sigma0 0.05, the Table 1 daemon row, whole-range bound -> raised; issue
11), of 200,000 uniform inputs:

| problem | without a target | truly invalid certified | certified | truly valid forwarded |
|---|---|---|---|---|
| nonconvex@150 | 52.7 % -> 0 % | 15 -> 12 (seed 5) | 18,535 -> 34,239 | 0.215 -> 0.393 |
| multimodal@150 | 24.6 % -> 0 % | 0 -> 0 | 6,370 -> 12,729 | 0.103 -> 0.199 |
| bar2@100 | 0 % -> 0 % | 0 -> 0 | 66,870 -> 71,200 | 0.731 -> 0.786 |
| quadrotor@300 | 0 % -> 0 % | 0 -> 0 | 49,837 -> 52,493 | 0.671 -> 0.705 |
| disjoint4@300 | 0 % -> 0 % | 0 -> 0 | 24,440 -> 25,498 | 0.507 -> 0.535 |
| bar10@300 | 2.1 % -> 2.1 % | 0 -> 1 (seed 2) | 8,110 -> 8,563 | 0.073 -> 0.076 |

nonconvex's targets misclassified went 11 -> 9 of seed 5's 1,000 (none on the other seeds). bar10
pays: its new bound is below the whole-range one on 6 of 10 fits, and seed 2's (0.198, against
0.297) certifies one input the truth puts 0.015 inside the invalid side, where the critic says 0.24
and the gate's smallest margin is 4.006 sd. On bar10 neither bound covers the critic's true
overestimate near the boundary (0.36-0.43 on these fits): there the gate does the work.

Tried and not kept (akmcs_cover seeds 0-9, sigma0 0.05, the Table 1 daemon row):

- the `qoi_distilled` critic on nonconvex (seeds 0-5): its own bound already let truly invalid
  inputs through on three of six fits (2, 5 and 41 of 20,000 on seeds 1, 0 and 5, against 0, 0 and
  17 with `qoi`), and it still left 36-74 % of the candidates without a target on four of them.
"""

from __future__ import annotations

import math

import numpy as np

CERT_GATE_COVERAGE = 0.95
"""The conformal quantile the classifier's held-out mistakes must lie within (`certification_bound`)."""
CERT_BAND = 0.1
"""Runs with ``|r| < CERT_BAND`` (reward units: ``|f_hat|``) are near the boundary."""
CERT_BAND_MAX = 0.25
"""The band widens to hold ``CERT_MIN_RUNS`` runs, but no further than this: runs farther out are not
near the boundary (nonconvex sac@150 seed 1 had 40 runs at eps_ref only out to |r| = 2.2, and a
bound from them let 443 invalid inputs of 20,000 through against the whole-range rule's 256). Set
after seeing seeds 0-2: the quadrotor's 40 nearest runs reach 0.18-0.21."""
CERT_MIN_RUNS = 40
"""Fewest calibration runs; with fewer held-out runs at or below eps_ref, no bound is given (the
daemon then keeps the whole-range rule)."""


def at_reference(eps, eps_ref: float) -> np.ndarray:
    """Which runs were made at or below the reference tolerance (a relative 1e-9 of slack for the
    rounding of a tolerance set to ``eps_ref``): the runs the error statistics prefer."""
    return np.asarray(eps, float) <= eps_ref * (1.0 + 1e-9)


def certification_bound(r, held, eps, eps_ref: float, misclassified, band: float = CERT_BAND,
                        min_runs: int = CERT_MIN_RUNS, gate_coverage: float = CERT_GATE_COVERAGE,
                        band_max: float = CERT_BAND_MAX, gated: bool = False) -> dict | None:
    """The model file's ``error_stats["certification"]`` from the runs' observed rewards ``r``,
    their held-out critic estimates ``held``, tolerances ``eps`` and ``misclassified`` (bool per run:
    the shipped classifier's held-out stand-in puts it on the other side of its observed label), or
    ``None`` (module docstring).

    ``bound`` (what a request must clear) and ``max`` (a replacement): the largest held-out
    overestimate of the ``n`` calibration runs, Theorem 2's maximum measured where it matters
    (conformal coverage ``n / (n + 1)``, ``coverage``). ``conformal``: the ``gate_coverage``
    quantile. ``misclassified_rbar``: the largest held-out ``|rbar|`` at a run at or below eps_ref
    that the classifier gets wrong (``misclassified_runs`` of them). Where that is above
    ``conformal`` the classifier errs where the critic would vouch for the input, which Theorem 2
    presumes it does not: ``gated`` (the model ships a sign gate) raises ``bound`` and ``max`` to
    it (``raised``), so that the certificate vouches at no such run; without a gate there is no
    bound. No bound either with fewer than ``min_runs`` runs at or below eps_ref within
    ``band_max`` of the boundary, nor without ``misclassified`` (not known, e.g.
    `training.refine`'s refit)."""
    r, held, eps = (np.asarray(v, float) for v in (r, held, eps))
    ok = np.isfinite(r) & np.isfinite(held)
    low = ok & at_reference(eps, eps_ref)
    if misclassified is None or low.sum() < min_runs:
        return None
    idx = np.flatnonzero(low)
    dist = np.abs(r[idx])
    order = np.argsort(dist, kind="stable")
    n = max(int((dist < band).sum()), min_runs)
    use = idx[order[:n]]
    if np.abs(r[use]).max() >= band_max:  # not enough runs near the boundary
        return None
    score = np.abs(held[use]) - np.abs(r[use])  # the overestimate: how much farther the critic says it is
    k = math.ceil((n + 1) * gate_coverage)
    conformal = float(np.sort(score)[min(k, n) - 1])
    wrong = low & np.asarray(misclassified, bool)  # where the observed label is to be believed
    floor = float(np.abs(held[wrong]).max()) if wrong.any() else 0.0
    if floor > conformal and not gated:
        return None
    largest = float(score.max())
    bound = max(largest, floor)
    return {
        "bound": bound,
        "max": bound,
        "raised": bound > largest,
        "coverage": float(n / (n + 1)),
        "conformal": conformal,
        "conformal_coverage": float(gate_coverage),
        "misclassified_rbar": floor,
        "misclassified_runs": int(wrong.sum()),
        "n": int(n),
        "band": float(np.abs(r[use]).max()),
        "runs_used": "eps <= eps_ref",
        "score": "|rbar_heldout| - |r| of the runs nearest the boundary",
        "method": "split-conformal: the largest of n scores",
    }
