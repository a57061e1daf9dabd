"""The certification bound a model file carries: the critic's held-out error measured near the
boundary, where Theorem 2's certificate is decided (issue 11).

Theorem 2 trusts the SVM's side of an input where ``|rbar| >= b``; it can only fail where the truth
crosses the boundary, so ``b`` must cover the critic's error *there*. The whole-range rule
(``mean_err + 4 sigma_err`` over every run, `mavguard.setpoint_filter.error_bound_of`) mixes in the
runs far from the boundary, where an adaptive sampler runs at up to 5 eps_ref and a critic errs the
most, and was up to ten times the critic's overestimate near the boundary (bar2 sac@100 seed 0: 0.62
against 0.058). `certification_bound` takes only the runs nearest the boundary.

What it claims (split conformal, one-sided upper quantile): let ``s_i = |rbar_i| - |r_i|`` be the
K-fold held-out overestimates of the distance to the boundary at the ``n`` calibration runs (each
run's critic fitted without it, against its observed reward). Only an overestimate can certify an
input on the wrong side (Theorem 2: the truth is at ``|f| = 0`` while ``|rbar| >= b``); an
underestimate only refuses a safe one, so it does not count. With ``k = ceil((n + 1) * coverage)``,
the ``k``-th smallest ``s_i`` bounds the held-out overestimate of one more run drawn like them with
probability at least ``coverage`` (exchangeability; Vovk et al.; Angelopoulos & Bates 2021, Sec. 1).
Where ours differs from the textbook case:

- the shipped critic is fitted on all runs, the scores come from the fold critics (cross-conformal,
  as in Barber et al.'s CV+: the fold critics see fewer runs, so their errors tend to be larger);
- the calibration runs are those the sampler chose nearest the boundary, not uniform inputs on it:
  the claim is for inputs distributed like them, not for every corner of the box;
- ``r_i`` is observed with noise (the run's tolerance, at most eps_ref here); near ``f = 0`` the
  noise makes ``|r_i|`` larger on average than ``|f_i|``, so ``s_i`` can understate the overestimate
  by about the noise. The safety of the result is therefore checked against the truth, not claimed
  from the quantile alone (RESULTS.md: no truly invalid input certified in 20,000 uniform ones).

Calibration runs: the runs at or below eps_ref that have a held-out estimate; of those, every run
with ``|r| < band``, and at least the ``min_runs`` of smallest ``|r|`` (the band widens to hold
them). With fewer than ``min_runs`` such runs there is no bound, and the daemon keeps the
whole-range rule. That is on purpose: eq. 12 lowers a run's tolerance only where the critic
believes the boundary is, so low-tolerance runs are the evidence that the sampler found the
boundary and that their errors say how well the critic knows it there. Runs at up to 5 eps_ref
are observed with up to five times the noise, and on the problems where the sampler has few
low-tolerance runs (multimodal, disjoint4, nonconvex at their budgets, seed 0) the critic errs by
far more at inputs no run is near than at the runs: a bound from those runs let the certificate
pass truly invalid inputs (8-107 in 20,000 uniform ones) that the whole-range bound held back or
passed as well (measured in /work/runs/t1/RESULTS.md on the branch that added this module).
"""

from __future__ import annotations

import math

import numpy as np

CERT_COVERAGE = 0.95
"""The coverage claimed (module docstring)."""
CERT_BAND = 0.1
"""Runs with ``|r| < CERT_BAND`` (reward units: ``|f_hat|``) are near the boundary."""
CERT_MIN_RUNS = 40
"""Fewest calibration runs; with fewer held-out runs at or below eps_ref, no bound is given (the
daemon then keeps the whole-range rule)."""


def certification_bound(r, held, eps, eps_ref: float, misclassified, coverage: float = CERT_COVERAGE,
                        band: float = CERT_BAND, min_runs: int = CERT_MIN_RUNS) -> dict | None:
    """The model file's ``error_stats["certification"]`` from the runs' observed rewards ``r``,
    their held-out critic estimates ``held`` and tolerances ``eps`` (module docstring), or ``None``
    when fewer than ``min_runs`` runs at or below ``eps_ref`` have a held-out estimate.

    ``bound``: the conformal quantile (what a request must clear); ``max``: the largest calibration
    error (Theorem 2's maximum, measured where it matters: what a replacement must clear).

    ``misclassified`` (bool per run): the runs the shipped classifier's held-out stand-in puts on
    the other side of their observed label. The certificate fails exactly where the classifier is
    wrong and ``|rbar| >= b``, so neither bound is less than the largest held-out ``|rbar|`` at those
    of them that are at or below eps_ref (``misclassified_rbar``; at up to 5 eps_ref an observed
    label is too noisy to say the classifier was wrong: on the quadrotor sac@300 seed 0 those runs
    would set it to 0.53). ``None`` (not known, e.g. `training.refine`'s refit): no bound."""
    r, held, eps = (np.asarray(v, float) for v in (r, held, eps))
    ok = np.isfinite(r) & np.isfinite(held)
    low = ok & (eps <= eps_ref * (1.0 + 1e-9))
    if misclassified is None or low.sum() < min_runs:
        return None
    idx = np.flatnonzero(low)
    dist = np.abs(r[idx])
    order = np.argsort(dist, kind="stable")
    n = max(int((dist < band).sum()), min_runs)
    use = idx[order[:n]]
    score = np.abs(held[use]) - np.abs(r[use])  # the overestimate: how much farther the critic says it is
    k = math.ceil((n + 1) * coverage)
    bound = float(np.sort(score)[k - 1]) if k <= n else float(score.max())  # k > n: the max, the most one can say
    wrong = low & np.asarray(misclassified, bool)  # where the observed label is to be believed
    floor = float(np.abs(held[wrong]).max()) if wrong.any() else 0.0
    return {
        "bound": max(bound, floor),
        "max": max(float(score.max()), floor),
        "conformal": bound,
        "misclassified_rbar": floor,
        "misclassified_runs": int(wrong.sum()),
        "coverage": float(coverage) if k <= n else float(n / (n + 1)),
        "n": int(n),
        "band": float(np.abs(r[use]).max()),
        "runs_used": "eps <= eps_ref",
        "score": "|rbar_heldout| - |r| of the runs nearest the boundary",
        "method": "split-conformal upper quantile",
    }
