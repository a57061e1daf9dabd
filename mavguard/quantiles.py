"""The two distribution quantiles the daemon needs, without scipy (the companion computer's install
has none): the chi-square quantile of the NIS and tracking cutoffs, the normal one of the critic's
error scale.

- ``normal_quantile(p)``: the standard library's ``NormalDist.inv_cdf`` (Wichura's AS 241, about
  1e-16 relative); scipy's ``norm.ppf`` is cephes' ``ndtri``: the two agree to an ulp or two.
- ``chi2_quantile(p, dof)``: ``x`` with ``P(chi2_dof > x) = 1 - p``, for a whole number of degrees
  of freedom. The upper tail has a closed form in ``y = x / 2``:
  even ``dof = 2m``: ``Q = e^-y sum_{i<m} y^i / i!``; odd ``dof = 2m + 1``:
  ``Q = erfc(sqrt y) + e^-y sum_{i<m} y^(i+1/2) / Gamma(i + 3/2)``: sums of positive terms, so
  ``Q`` is accurate to a few ulp however small it is. Newton's method on ``log Q`` from the
  Wilson-Hilferty start, kept inside a bracket, finds the root to an ulp or two; scipy's
  ``chi2.ppf`` (``2 gammaincinv(dof / 2, p)``) agrees to about 1e-14 relative
  (``tests/test_quantiles.py``).

Neither is bit for bit scipy's: the chi-square cutoffs of the defaults come out equal to scipy's
(1e-7 with 3 dof) and within two ulp of it (1e-10 with 10), and the normal quantile of the
critic's error scale (0.9975) one ulp above scipy's, so the standardized detector statistic differs from the scipy
build's by at most 4e-16 relative (replays of the four shared logs: the same events, intervals and
counters; only that statistic's last bit). The decisions are the same
(``tests/test_same_decisions.py``).
"""

from __future__ import annotations

import math
from statistics import NormalDist

_NORMAL = NormalDist()


def normal_quantile(p: float) -> float:
    """The standard normal quantile of ``p`` in (0, 1)."""
    return _NORMAL.inv_cdf(float(p))


def chi2_sf(x: float, dof: int) -> float:
    """``P(chi2_dof > x)`` for a whole ``dof`` >= 1 (the closed form of the module docstring).

    Accurate while ``e^(-x/2)`` is a normal double (``x`` below about 1400): the cutoffs' range
    (``dof`` <= 1000, tail >= 1e-15) ends at ``x`` = 1397.6. Beyond, it underflows towards 0."""
    if x <= 0.0:
        return 1.0
    y = 0.5 * x
    m, odd = divmod(int(dof), 2)
    term = math.exp(-y)
    if odd:
        total = math.erfc(math.sqrt(y))
        term *= 2.0 * math.sqrt(y / math.pi)  # e^-y y^(1/2) / Gamma(3/2)
        for i in range(m):
            total += term
            term *= y / (i + 1.5)
        return total
    total = 0.0
    for i in range(m):
        total += term
        term *= y / (i + 1)
    return total


def log_chi2_sf(x: float, dof: int) -> float:
    """``log P(chi2_dof > x)`` for a whole ``dof`` >= 1: `chi2_sf`'s closed form summed in logs, so
    it does not underflow however far out (the window check's exact tail needs that)."""
    if x <= 0.0:
        return 0.0
    y = 0.5 * x
    m, odd = divmod(int(dof), 2)
    if odd:
        t = math.sqrt(y)
        if y < 600.0:
            logs = [math.log(math.erfc(t))]
        else:  # log erfc(t), asymptotic: e^-t^2 / (t sqrt pi) (1 - 1/(2t^2) + 3/(4t^4) - 15/(8t^6))
            u = 1.0 / (2.0 * y)
            logs = [-y - math.log(t * math.sqrt(math.pi)) + math.log1p(-u + 3.0 * u * u - 15.0 * u ** 3)]
        logs += [-y + (i + 0.5) * math.log(y) - math.lgamma(i + 1.5) for i in range(m)]
    else:
        logs = [-y + i * math.log(y) - math.lgamma(i + 1.0) for i in range(m)]
    top = max(logs)
    return top + math.log(sum(math.exp(v - top) for v in logs))


def _log_pdf(x: float, dof: int) -> float:
    k = 0.5 * dof
    return (k - 1.0) * math.log(x) - 0.5 * x - k * math.log(2.0) - math.lgamma(k)


def chi2_quantile(p: float, dof: int = 3) -> float:
    """The chi-square quantile ``p`` (in (0, 1)) with ``dof`` (a whole number >= 1) degrees of freedom."""
    if dof != int(dof) or dof < 1:
        raise ValueError(f"dof must be a whole number >= 1, not {dof!r}")
    dof = int(dof)
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), not {p!r}")
    q = 1.0 - p  # exact for p >= 0.5 (the cutoffs' upper tails), as scipy takes it
    log_q = math.log(q)
    z = normal_quantile(p)
    c = 2.0 / (9.0 * dof)
    x = max(dof * (1.0 - c + z * math.sqrt(c)) ** 3, 1e-8)  # Wilson-Hilferty
    lo, hi = 0.0, math.inf
    for _ in range(200):
        sf = chi2_sf(x, dof)
        if sf > q:
            lo = x
        else:
            hi = x
        if sf <= 0.0:
            x = 0.5 * (lo + x)
            continue
        # Newton on g(x) = log Q(x) - log q, g'(x) = -pdf(x) / Q(x)
        step = (math.log(sf) - log_q) / math.exp(_log_pdf(x, dof) - math.log(sf))
        new = x + step
        if not lo < new < hi:  # outside the bracket: bisect (or double while there is no upper end)
            new = 0.5 * (lo + hi) if math.isfinite(hi) else 2.0 * max(x, lo)
        if abs(new - x) <= 2.0 * math.ulp(x):
            return new
        x = new
    return x
