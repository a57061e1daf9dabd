"""The daemon's quantiles without scipy: the chi-square cutoffs and the normal scale agree with
scipy's to about 1e-14 relative over the configurable range (scipy is in the ``train`` extra;
without it the comparisons are skipped, the self-checks are not)."""

from __future__ import annotations

import math

import pytest

from mavguard.quantiles import chi2_quantile, chi2_sf, normal_quantile

DOFS = list(range(1, 41)) + [60, 100, 250, 500, 1000]
TAILS = [1e-15, 1e-12, 1e-10, 1e-7, 1e-5, 1e-3, 0.01, 0.05, 0.1, 0.3, 0.5]


@pytest.mark.parametrize("dof", [1, 2, 3, 10, 1000])
def test_the_quantile_is_the_root_of_the_tail(dof):
    for tail in TAILS:
        p = 1.0 - tail
        q = 1.0 - p  # the tail p stands for (1e-15 is not one minus a double)
        x = chi2_quantile(p, dof)
        assert chi2_sf(x * (1 - 1e-13), dof) > q > chi2_sf(x * (1 + 1e-13), dof), (dof, tail, x)
        assert chi2_sf(x, dof) == pytest.approx(q, rel=1e-13)


def test_closed_forms_of_small_dofs():
    for x in (0.01, 0.5, 3.0, 17.0, 80.0):
        assert chi2_sf(x, 2) == pytest.approx(math.exp(-x / 2), rel=1e-15)
        assert chi2_sf(x, 1) == pytest.approx(math.erfc(math.sqrt(x / 2)), rel=1e-15)
    assert chi2_quantile(1.0 - 1e-7, 2) == pytest.approx(-2.0 * math.log(1.0 - (1.0 - 1e-7)), rel=1e-14)


def test_bad_arguments_are_refused():
    for p, dof in ((1.0, 3), (0.0, 3), (0.5, 0), (0.5, 2.5)):
        with pytest.raises(ValueError):
            chi2_quantile(p, dof)


def test_chi2_agrees_with_scipy():
    stats = pytest.importorskip("scipy.stats")
    worst = 0.0
    for dof in DOFS:
        for tail in TAILS:
            ours, theirs = chi2_quantile(1.0 - tail, dof), float(stats.chi2.ppf(1.0 - tail, dof))
            worst = max(worst, abs(ours - theirs) / theirs)
            x = 0.5 + 0.37 * dof * (1 + tail)
            assert chi2_sf(x, dof) == pytest.approx(float(stats.chi2.sf(x, dof)), rel=1e-13)
    assert worst < 2e-14, worst
    # the default cutoffs (detector.nis_alpha 1e-7 with 3 dof, tracking 1e-10 with 10)
    assert chi2_quantile(1.0 - 1e-7, 3) == pytest.approx(float(stats.chi2.ppf(1.0 - 1e-7, 3)), rel=1e-15)
    assert chi2_quantile(1.0 - 1e-10, 10) == pytest.approx(float(stats.chi2.ppf(1.0 - 1e-10, 10)), rel=1e-15)


def test_normal_agrees_with_scipy():
    stats = pytest.importorskip("scipy.stats")
    for i in range(2001):
        p = 0.5 + 0.5 * (0.5 + i * (0.99999 - 0.5) / 2000)  # 0.5 + 0.5 * critic_error_quantile over its range
        assert normal_quantile(p) == pytest.approx(float(stats.norm.ppf(p)), rel=1e-15, abs=1e-300)
