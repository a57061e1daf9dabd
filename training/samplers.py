"""Every sampler by name: a fixed registry, built once at import.

    random, greedy                              `training.baselines`
    sac, sac_paper, greedy_ac                   `training.algorithm1`
    qoi_akmcs, akmcs_cover, akmcs_fixed         `training.qoi_sampler`
    basudhar_missoum, gp_straddle, skactiveml_us  `training.anchors`

Each of those modules imports only the base (`training.sampler`), never this one or each other's
samplers, so the registry is a plain dict. ``skactiveml_us`` needs the optional scikit-activeml
package: whether it is installed is decided when `training.anchors` is imported, and without it
the entry is a factory that raises `ConfigError` saying what to install.
"""

from __future__ import annotations

from mavguard.errors import ConfigError

from .algorithm1 import GreedyACSampler, PaperSACSampler, SACSampler
from .anchors import SKACTIVEML_AVAILABLE, BasudharMissoumSampler, GPStraddleSampler, SkactivemlUncertaintySampler
from .baselines import GreedySampler, RandomSampler
from .qoi_sampler import QoIAKMCSCoverSampler, QoIAKMCSFixedSampler, QoIAKMCSSampler
from .sampler import Sampler


def missing_dependency(name: str, package: str):
    """A registry entry for sampler ``name`` whose optional ``package`` is not installed."""

    def unavailable() -> Sampler:
        raise ConfigError("sampler", f"{name!r} needs the optional package {package}, which is not installed",
                          f"pip install {package}, or another sampler")

    return unavailable


SAMPLERS = {
    "random": RandomSampler,
    "greedy": GreedySampler,
    "greedy_ac": GreedyACSampler,
    "sac": SACSampler,
    "sac_paper": PaperSACSampler,
    "qoi_akmcs": QoIAKMCSSampler,
    "akmcs_cover": QoIAKMCSCoverSampler,
    "akmcs_fixed": QoIAKMCSFixedSampler,
    "basudhar_missoum": BasudharMissoumSampler,
    "gp_straddle": GPStraddleSampler,
    "skactiveml_us": (SkactivemlUncertaintySampler if SKACTIVEML_AVAILABLE
                      else missing_dependency("skactiveml_us", "scikit-activeml")),
}
DEFAULT_SAMPLER = "akmcs_cover"
"""`mavguard-train fit`'s and the bench's default, by measurement (issue 11; 10 seeds, sigma0 0.05,
the shipped model's misclassification in %), akmcs_cover (with its eq. 12 tolerance, `COVER_CONFIG`)
against sac: bar2@100 0.67 against 0.59, nonconvex@150 0.97 against 2.20, multimodal@150 0.53
against 3.50, disjoint4@300 0.56 against 7.07, quadrotor@300 0.58 against 0.64, bar10@300 5.18
against 4.96 (sac's before bar10's wider kernels got twice the points,
`RegressionSVMConfig.wide_points`). Its mean cost, in runs at sigma0: bar2 76 against 583,
quadrotor 231 against 479, bar10 242 against about 1,200 (sac seeds 0-1). Algorithm 1 (``sac``)
puts its runs where its critic believes the boundary is and misses what the critic has not seen
(multimodal's and disjoint4's other modes); the cover's Sobol share finds them, and a Gaussian
process per QoI knows where it is unsure. On the quadrotor ``sac``'s
runs at 0.2 eps_ref give the daemon's certificate a tighter critic bound (Table 1 through the
daemon's selector, seeds 0-2: bound 0.150 against 0.152, 0.68 of the truly valid requests pass
unchanged against 0.65), so the flight model of the README and ``make demo`` names ``sac``."""


def make_sampler(name: str) -> Sampler:
    """A fresh sampler by its registry name (`ConfigError` for an unknown one)."""
    try:
        factory = SAMPLERS[name]
    except KeyError:
        raise ConfigError("sampler", f"{name!r} is not a sampler", ", ".join(SAMPLERS)) from None
    return factory()
