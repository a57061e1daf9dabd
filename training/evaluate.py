"""How good is a trained envelope? Misclassification against the noise-free truth, and Table 1.

Misclassification (Figs. 8-13): the share of the problem's fixed 10,000 uniform test inputs whose
SVM label differs from the truth. Table 1 (Section VII.B): ``C = 1,000`` random candidate inputs;
for each, Algorithm 2 picks a target among ``D`` perturbations (the one the critic thinks safest
that the SVM calls valid); the misclassification on the candidates is compared with that on the
targets.
"""

from __future__ import annotations

import numpy as np

from mavguard.box import InputBox
from mavguard.model import EnvelopeModel
from mavguard.selector import Selector, SelectorSettings

from .problem import Problem

TABLE1_CANDIDATES = 1000
TABLE1_SEED = 1


def misclassification(model: EnvelopeModel, problem: Problem) -> float:
    """Share of the fixed test set the model labels differently from the noise-free truth."""
    return float(np.mean(model.predict_valid(problem.test_set) != problem.test_labels))


def table1(model: EnvelopeModel, problem: Problem, n: int = TABLE1_CANDIDATES, candidates: int = 64,
           sigma_alpha_unit: float = 0.1, seed: int = TABLE1_SEED) -> dict:
    """Algorithm 2 over ``n`` random candidates: misclassification on candidates vs on targets.

    The paper leaves sigma_alpha open; ours: 0.1 of the half-width of each input (``sigma_alpha_unit``
    in the normalized space), all input dimensions perturbed as in Section VII.B. A candidate for
    which Algorithm 2 returns nothing has no target and is left out of the target rate (counted
    in ``no_target``).
    """
    rng = np.random.default_rng(seed)
    a = problem.box.uniform(n, rng)
    settings = SelectorSettings(mode="paper", candidates=candidates, sigma_alpha=sigma_alpha_unit,
                                state_perturbations=0, path_points=0, line_candidates=0)
    selector = Selector(_unit_model(model), settings, controls=tuple(range(problem.dim)))
    targets = []
    for x in problem.box.to_unit(a):
        sel = selector.select(x, rng)
        if sel.a is not None:
            targets.append(problem.box.from_unit(np.clip(sel.a, -1.0, 1.0)))
    t = np.array(targets).reshape(-1, problem.dim)
    cand_rate = float(np.mean(model.predict_valid(a) != problem.true_valid(a)))
    targ_rate = float(np.mean(model.predict_valid(t) != problem.true_valid(t))) if len(t) else float("nan")
    return {
        "candidates": cand_rate,
        "targets": targ_rate,
        "no_target": int(n - len(t)),
        "candidates_truly_valid": float(np.mean(problem.true_valid(a))),
        "targets_truly_valid": float(np.mean(problem.true_valid(t))) if len(t) else float("nan"),
        "n": int(n),
        "D": int(candidates),
    }


def _unit_model(model: EnvelopeModel) -> EnvelopeModel:
    """The same SVM and critic over the normalized box ``[-1, 1]^n`` (where they live anyway), so
    that one ``sigma_alpha`` perturbs every dimension by the same share of its range."""
    box = InputBox(model.box.names, (-1.0,) * model.box.dim, (1.0,) * model.box.dim)
    return EnvelopeModel(box, model.envelope, model.svm, model.critic, model.error_stats, model.meta)
