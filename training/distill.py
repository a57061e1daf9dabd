"""A QoI critic distilled from the Gaussian processes (issue 11, branch distill): the shipped
critic's MLP format (`CriticParams`, ``output = "qoi"``; the daemon is unchanged), fitted not to the
runs' noisy QoIs but to the posterior-mean QoIs of `training.classifier.qoi_gp` at many inputs,
uniform and near the GP's boundary.

Why: on the quadrotor at 300 runs the GP's sign is about twice as accurate a classifier as the
run-trained MLP's (0.6 % against 1.3 % misclassified), and Theorem 2's certification bound is the
critic's largest held-out overestimate near the boundary (`training.certification`). The GP weighs
each run by its known noise (``eps |y|``) and picks its smoothness per input by likelihood; the MLP
with its one L2 penalty does neither. The MLP is then trained on noise-free targets where they
matter (``near`` inputs within ``band`` of the GP's boundary), so its error is the GP's plus the
distillation's.

Held out honestly: the K-fold error statistics refit the GP without each fold and distil from it
(`training.trainer._cross_validate`), so the certification scores are those of a critic that never
saw the scored run, directly or through the GP. A distilled critic is not offered to the classifier
as a source of its own (it is a lossy copy of ``gp``).

Measured (issue 11, branch distill; quadrotor sac@300, sigma0 0.05, the same runs refitted after the
loop; tuned on seeds 100-101, reported on 0-1). "true over" is the largest ``|rbar| - |f|`` at the
inputs of 20,000 uniform ones with noise-free ``|f| < 0.05``; Table 1 daemon row; 0 targets invalid
and 0 certified invalid of 20,000 uniform inputs on every row:

| seed | critic | critic sign misclassified | true over | bound (field / daemon) | valid_unchanged |
|---|---|---|---|---|---|
| 100 | qoi | 2.32 % | 0.177 | none / 0.149 | 0.652 |
| 100 | qoi_distilled | 0.74 % | 0.047 | 0.096 | 0.765 |
| 101 | qoi | 1.60 % | 0.121 | none / 0.181 | 0.618 |
| 101 | qoi_distilled | 0.76 % | 0.065 | none / 0.135 | 0.698 |
| 0 | qoi | 1.54 % | 0.106 | 0.074 | 0.826 |
| 0 | qoi_distilled | 0.74 % | 0.034 | none / 0.079 | 0.818 |
| 1 | qoi | 2.08 % | 0.132 | 0.096 | 0.767 |
| 1 | qoi_distilled | 1.28 % | 0.061 | 0.056 | 0.869 |

The critic is far nearer the truth on every seed, but the bound is not set by the truth: its 40
held-out scores are against noisy observed rewards (noise ~0.05 in ``f`` at eps_ref), and its gate
(`training.certification`) compares the classifier's held-out sign with the runs' noisy labels. On
seed 0 all three runs that withheld the field had observed labels that the truth contradicts (the
GP's sign was right: one at true ``f`` -0.071, observed +0.024, held-out ``rbar`` -0.080 with
``max_iter`` 2,000). So share rose on three seeds of four and fell on seed 0 (0.826 -> 0.818).
Tried and not kept: ``alpha`` 1.0 (true over 0.062-0.110); 3,000 + 1,000 inputs at ``alpha`` 1.0,
which on seed 1 wrote a bound of 0.053 under
a true overestimate of 0.092 and certified 1 truly invalid input of 20,000 (0.874 unchanged).
On seed 1 the field's bound (0.056) lies below the critic's true overestimate (0.061), as it does
on main for both seeds (0.074 against 0.106, 0.096 against 0.132): the certificate stays safe there
only because the SVM is also right.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DistillConfig:
    """Where the GP is queried and how the MLP is fitted to it."""

    pool: int = 20_000
    """Uniform inputs at which the GP's ``f_hat`` picks the ``near`` ones."""
    band: float = 0.15
    """``|f_hat|`` of the GP below which a pool input is near the boundary."""
    near: int = 1500
    uniform: int = 500
    alpha: float = 0.1
    """L2 penalty of the distilled MLP (sklearn's, divided by the number of samples). The targets
    are noise-free, so less than the run-trained critic's 1.0: on quadrotor sac@300 the critic's
    largest true overestimate near the boundary (|f| < 0.05) was, at 1.0 / 0.1, 0.062 / 0.045
    (seed 100), 0.081 / 0.065 (101), 0.110 / 0.037 (0), 0.090 / 0.062 (1)."""
    max_iter: int = 600
    """L-BFGS's iteration cap. 2,000 (the run-trained critic's) on seeds 100 / 101 / 0 / 1: true over
    0.045 / 0.065 / 0.037 / 0.062, valid_unchanged 0.773 / 0.698 / 0.797 / 0.869; 600: 0.047 /
    0.065 / 0.034 / 0.061, 0.765 / 0.698 / 0.818 / 0.869. Not faster: L-BFGS mostly stops on its
    tolerance first (seed 0's 2,300 points: 3.1-3.2 s at 600, 3.4-4.0 s at 2,000). Each distilled
    critic costs ~4-5 s (inputs 1-2 s, MLP ~3 s) against the run-trained one's 0.3 s; it is fitted
    four times (shipped + 3 folds; the GPs are the ``gp`` source's, fitted anyway), so the
    quadrotor sac@300 fit went from 40.7 / 45.7 / 48.9 / 53.1 s to 66.1 / 66.9 / 68.3 / 70.0 s."""


def distill_inputs(gp, envelope, dim: int, rng: np.random.Generator, config: DistillConfig) -> np.ndarray:
    """The inputs the MLP learns the GP at: ``near`` pool inputs within ``band`` of the GP's
    boundary (fewer if the pool has fewer), then ``uniform`` fresh uniform ones."""
    pool = rng.uniform(-1.0, 1.0, size=(config.pool, dim))
    f = np.nan_to_num(envelope.f_hat(gp(pool)), nan=-1.0)
    near = pool[np.abs(f) < config.band][: config.near]
    return np.vstack([near, rng.uniform(-1.0, 1.0, size=(config.uniform, dim))])


def distill_data(gp, X: np.ndarray, envelope, seed: int, config: DistillConfig = DistillConfig()) -> tuple[np.ndarray, np.ndarray]:
    """What the MLP learns (`training.trainer.distilled_critic`): `distill_inputs` and the runs ``X``
    themselves, with ``gp``'s posterior-mean QoIs there (``gp``: unit inputs -> QoIs)."""
    x = np.vstack([distill_inputs(gp, envelope, X.shape[1], np.random.default_rng([seed, 23]), config), X])
    return x, gp(x)
