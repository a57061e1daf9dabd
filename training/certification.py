"""The certification bound a model file carries: the critic's held-out error measured near the
boundary, where Theorem 2's certificate is decided (issue 11).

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
refuses a safe one, so it does not count. The bound is the ``k``-th smallest ``s_i``,
``k = ceil((n + 1) * 40 / 41)`` (``CERT_MIN_RUNS`` = 40): at one more run drawn like them, the
held-out critic overstates the distance by no more than that with probability at least
``k / (n + 1) >= 40 / 41 = 0.976`` (exchangeability, Vovk et al.; Angelopoulos & Bates 2021, Sec. 1).
Up to 80 runs ``k = n``: the largest, as a sac quadrotor fit with its 40 runs has. The largest of
more runs is a rarer tail than the claim needs, and a sampler that puts more runs at the boundary
got a looser bound for it: akmcs_cover's quadrotor fits have 172-183 (the largest 0.12-0.17 against
a 0.976 quantile of 0.067-0.088; seeds 0-2). The 0.95 quantile instead let 2 truly invalid inputs of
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
  near than at the runs: a bound from all runs let 8-107 truly invalid inputs of 20,000 through.
  A looser run could join with its score raised by ``z`` noise sd of its margin (``|f| >= |r| -
  |noise|``), but the looser runs near the boundary are mostly at 5 eps_ref (sd about 0.25): with
  ``z = 2`` the 40/41 quantile goes from 0.067-0.088 to 0.59-0.65 on quadrotor akmcs_cover seeds 0-2
  (sac seeds 0-1: 0.074-0.096 to 0.75-0.93), above the whole-range bound, so they do not join;
- the classifier's held-out stand-in gets a run wrong whose observed label is to be believed where
  the held-out critic says it is farther from the boundary than the 0.95 quantile of the
  overestimates: Theorem 2 presumes the classifier right wherever the critic vouches, and there it
  is not (bar10 and two of three bar2 seeds; on bar10 a lower bound let 41 invalid inputs through
  where the whole-range one let 8). A label is believed at a run at or below eps_ref where the
  simulator's noise (Section VII.A: ``eps * |y|`` on each QoI, so ``eps |y_b| / s_b`` on the binding
  margin) flips it with probability at most ``CERT_SURE_FLIP`` (`training.svm.label_flip_prob`). It
  used to be every run at or below eps_ref (still so without ``p_flip``), but at the boundary those
  are coin flips: of akmcs_cover's quadrotor runs at eps_ref within 0.1 of it, 64-70 of 172-183
  have the wrong observed label against the truth, so any classifier is "wrong" at a third of them
  and the field was never written (seeds 0-2). Fewer runs are believed than before, so a fit that
  had the field keeps it (with the same stand-in). Looser runs are not believed however sure their label looks: in 19 fits,
  three runs at 4.5-5 eps_ref with ``P <= 0.02`` had the wrong label against the truth (quadrotor sac
  seed 2, akmcs_cover seeds 3 and 5), and with them the gate withheld sac seed 2's field; the binding
  limit's noise with the observed ``|y|`` understates a loose run's (another limit's noise, ``|y|``
  itself off by up to ``2 eps``). Assumed: that noise model; at eps_ref, 1-2 believed labels per
  quadrotor fit were wrong against 0.3-0.4 expected, which can only withhold the field.

Measured on seeds 0-2 of the six problems when this module was added (issue 11): it lowers the
bound on the quadrotor (0.109-0.275 to 0.069-0.096) and leaves the others their old bound (bar2 seed
1 gets the field, at its old 0.199).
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
daemon then keeps the whole-range rule). It also sets the bound's coverage, ``40 / 41``, at any ``n``."""
CERT_SURE_FLIP = 0.025
"""The gate believes the observed label of a run at or below eps_ref where noise flips it with at most
this probability (`training.svm.label_flip_prob`: ``|f_obs| >=`` 1.96 noise sd of its binding margin)."""


def at_reference(eps, eps_ref: float) -> np.ndarray:
    """Which runs were made at or below the reference tolerance (a relative 1e-9 of slack for the
    rounding of a tolerance set to ``eps_ref``): the runs the error statistics prefer."""
    return np.asarray(eps, float) <= eps_ref * (1.0 + 1e-9)


def certification_bound(r, held, eps, eps_ref: float, misclassified, band: float = CERT_BAND,
                        min_runs: int = CERT_MIN_RUNS, gate_coverage: float = CERT_GATE_COVERAGE,
                        band_max: float = CERT_BAND_MAX, p_flip=None) -> dict | None:
    """The model file's ``error_stats["certification"]`` from the runs' observed rewards ``r``,
    their held-out critic estimates ``held``, tolerances ``eps`` and ``misclassified`` (bool per run:
    the shipped classifier's held-out stand-in puts it on the other side of its observed label), or
    ``None`` (module docstring). ``p_flip``: each run's probability that noise flipped its observed
    label (`training.svm.label_flip_prob`); the gate believes the runs at or below eps_ref whose
    label it flips rarely, or, without it, every run at or below eps_ref.

    ``bound`` (what a request must clear): the ``k``-th smallest held-out overestimate of the ``n``
    calibration runs, ``k = ceil((n + 1) * min_runs / (min_runs + 1))`` -- the largest up to
    ``2 min_runs`` runs, so conformal coverage ``k / (n + 1) >= min_runs / (min_runs + 1)``
    (``coverage``) whatever ``n``; ``max`` (a replacement): the largest, Theorem 2's maximum
    measured where it matters. ``conformal``: the ``gate_coverage`` quantile.
    ``misclassified_rbar``: the largest held-out ``|rbar|`` at a run whose observed label is believed
    and that the classifier gets wrong (``misclassified_runs`` of them). No bound when that is above
    ``conformal`` -- the classifier errs where the critic would vouch for the input, which Theorem 2
    presumes it does not -- nor with fewer than ``min_runs`` runs at or below eps_ref within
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
    score = np.sort(np.abs(held[use]) - np.abs(r[use]))  # the overestimate: how much farther the critic says it is
    k = math.ceil((n + 1) * gate_coverage)
    conformal = float(score[min(k, n) - 1])
    believed = low if p_flip is None else low & (np.asarray(p_flip, float) <= CERT_SURE_FLIP)
    wrong = believed & np.asarray(misclassified, bool)  # where the observed label is to be believed
    floor = float(np.abs(held[wrong]).max()) if wrong.any() else 0.0
    if floor > conformal:
        return None
    rank = -(-(n + 1) * min_runs // (min_runs + 1))  # ceil, in integers: the largest while n < 2 min_runs + 1
    return {
        "bound": float(score[min(rank, n) - 1]),
        "max": float(score[-1]),
        "coverage": float(min(rank, n) / (n + 1)),
        "rank": int(min(rank, n)),
        "conformal": conformal,
        "conformal_coverage": float(gate_coverage),
        "misclassified_rbar": floor,
        "misclassified_runs": int(wrong.sum()),
        "believed": "eps <= eps_ref" if p_flip is None else f"eps <= eps_ref, P(label flipped) <= {CERT_SURE_FLIP}",
        "n": int(n),
        "band": float(np.abs(r[use]).max()),
        "runs_used": "eps <= eps_ref",
        "score": "|rbar_heldout| - |r| of the runs nearest the boundary",
        "method": "split-conformal: the rank-th smallest of n scores",
    }
