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
"""`mavguard-train fit`'s and the bench's default, by measurement (issue 11): `COVER_CONFIG`, with
its eq. 12 tolerance. Algorithm 1 (``sac``) puts its runs where its critic believes the boundary is
and misses what the critic has not seen (multimodal's and disjoint4's other modes); the cover's
Sobol share finds them, and a Gaussian process per QoI knows where it is unsure. The measurements
behind the choice (10 seeds, sigma0 0.05: against ``sac``, and against ``greedy`` and ``random`` at
the final budget and at equal cost, with where it is behind) have one home, the README's "Samplers"
section, and ``mavguard-train bench`` reproduces them. The flight model of the README and ``make
demo`` names ``sac``: on the quadrotor its runs at 0.2 eps_ref give the daemon's certificate a
tighter critic bound (the same section)."""


def make_sampler(name: str) -> Sampler:
    """A fresh sampler by its registry name (`ConfigError` for an unknown one)."""
    try:
        factory = SAMPLERS[name]
    except KeyError:
        raise ConfigError("sampler", f"{name!r} is not a sampler", ", ".join(SAMPLERS)) from None
    return factory()
