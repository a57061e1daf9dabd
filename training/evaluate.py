"""How good is a trained envelope? Misclassification against the noise-free truth, and Table 1.

Misclassification (Figs. 8-13): the share of the problem's fixed 10,000 uniform test inputs whose
SVM label differs from the truth. Table 1 (Section VII.B): ``C = 1,000`` random candidate inputs;
for each, a selector picks a target; the misclassification on the candidates is compared with that
on the targets. Two selectors (`TABLE1_SELECTORS`), on the same seeded candidates:

- ``paper``: Algorithm 2 literally (the paper's protocol, kept for reproduction): among ``D``
  perturbations, the one the critic thinks safest that the SVM calls valid;
- ``daemon``: what ``mavguard run`` does with each candidate as a setpoint, with the settings it
  loads by default (`DaemonConfig().filter`, the bounds from the model file by
  `mavguard.setpoint_filter.filter_bounds`): forward it if `Selector.check` certifies it, else the
  minimax selector's replacement, else nothing (the daemon's fallback; counted as no target).
"""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np

from mavguard.box import InputBox
from mavguard.config import DaemonConfig
from mavguard.model import EnvelopeModel
from mavguard.monitor import INPUTS
from mavguard.selector import Selector, SelectorSettings
from mavguard.setpoint_filter import filter_bounds, selector_settings
from mavguard.svm_kernel import DEC_GUARD

from .problem import Problem

TABLE1_CANDIDATES = 1000
TABLE1_SEED = 1
TABLE1_SELECTORS = ("paper", "daemon")


def misclassification(model: EnvelopeModel, problem: Problem) -> float:
    """Share of the fixed test set the model labels differently from the noise-free truth."""
    return float(np.mean(model.predict_valid(problem.test_set) != problem.test_labels))


def table1(model: EnvelopeModel, problem: Problem, n: int = TABLE1_CANDIDATES, candidates: int = 64,
           sigma_alpha_unit: float = 0.1, seed: int = TABLE1_SEED, selector: str = "paper") -> dict:
    """Table 1 over ``n`` random candidates with ``selector`` (`TABLE1_SELECTORS`): misclassification
    on the candidates vs on the targets. A candidate that gets no target is left out of the target
    rate (counted in ``no_target``).

    ``paper``: the paper leaves sigma_alpha open; ours: 0.1 of the half-width of each input
    (``sigma_alpha_unit`` in the normalized space), all input dimensions perturbed as in Section
    VII.B, ``D = candidates``. ``daemon``: `daemon_selector` (``candidates`` and
    ``sigma_alpha_unit`` are not used there: the daemon's own settings apply).
    """
    if selector not in TABLE1_SELECTORS:
        raise ValueError(f"selector {selector!r} is not one of {TABLE1_SELECTORS}")
    rng = np.random.default_rng(seed)
    a = problem.box.uniform(n, rng)
    if selector == "paper":
        settings = SelectorSettings(mode="paper", candidates=candidates, sigma_alpha=sigma_alpha_unit,
                                    state_perturbations=0, path_points=0, line_candidates=0)
        sel, unit, extra = Selector(_unit_model(model), settings, controls=tuple(range(problem.dim))), True, {}
    else:
        sel, unit, extra = daemon_selector(model)
    kinds: Counter = Counter()
    lost: Counter = Counter()  # truly valid candidates the daemon does not forward as they are, by reason
    forwarded_valid = 0  # truly valid candidates it does forward as they are
    targets = []
    truly = problem.true_valid(a)
    for x, ok in zip(problem.box.to_unit(a) if unit else a, truly):
        check = sel.check(x) if selector == "daemon" else None
        if check is not None and not check.certified and ok:
            lost[lost_reason(sel, x, check)] += 1
        if check is not None and check.certified:  # the daemon's fast path: forwarded as it is
            kind, t = "certified", x
            forwarded_valid += bool(ok)
        else:
            pick = sel.select(x, rng)
            kind, t = pick.kind, pick.a
        kinds[kind] += 1
        if t is not None:
            targets.append(problem.box.from_unit(np.clip(t, -1.0, 1.0)) if unit else t)
    t = np.array(targets).reshape(-1, problem.dim)
    cand_rate = float(np.mean(model.predict_valid(a) != problem.true_valid(a)))
    targ_rate = float(np.mean(model.predict_valid(t) != problem.true_valid(t))) if len(t) else float("nan")
    out = {
        "candidates": cand_rate,
        "targets": targ_rate,
        "no_target": int(n - len(t)),
        "candidates_truly_valid": float(np.mean(problem.true_valid(a))),
        "targets_invalid": int(np.sum(~problem.true_valid(t))) if len(t) else 0,
        "targets_truly_valid": float(np.mean(problem.true_valid(t))) if len(t) else float("nan"),
        "n": int(n),
        "D": int(sel.settings.candidates),
    }
    if selector == "daemon":
        out.update(extra, selector="daemon", kinds=dict(sorted(kinds.items())), valid_lost=dict(sorted(lost.items())),
                   valid_unchanged=float(forwarded_valid / max(int(truly.sum()), 1)),
                   boundary_overestimate=boundary_overestimate(model, problem, n=20 * n),
                   certified_uniform=certified_uniform(sel, unit, problem, n=20 * n))
    return out


def certified_uniform(sel: Selector, unit: bool, problem: Problem, n: int = 20_000, seed: int = TABLE1_SEED) -> dict:
    """What the daemon's certificate alone (`Selector.check`, no replacement) lets through on ``n``
    seeded uniform inputs: how many, how many of them are truly invalid (what the error bound must
    prevent), and the share of the truly valid ones it forwards as they are."""
    a = problem.box.uniform(n, np.random.default_rng([seed, 2]))
    truly = problem.true_valid(a)
    x = problem.box.to_unit(a) if unit else a
    ok = np.array([sel.check(v).certified for v in x], bool)
    return {"n": int(n), "certified": int(ok.sum()), "certified_invalid": int((ok & ~truly).sum()),
            "valid_certified": float((ok & truly).sum() / max(int(truly.sum()), 1))}


def boundary_overestimate(model: EnvelopeModel, problem: Problem, n: int = 20_000, near: float = 0.05,
                          seed: int = TABLE1_SEED) -> dict:
    """How far the critic overstates the distance to the boundary where the truth is on it.

    Theorem 2 trusts the SVM's side where ``|rbar| >= b``; that fails exactly where the truth
    crosses (``f = 0``) while the critic says ``|rbar| >= b``. So the bound the certificate needs is
    the critic's overestimate ``|rbar| - |f|`` at inputs with ``|f| < near`` (``n`` seeded uniform
    inputs, the problem's noise-free truth): its ``max``, ``q999`` and ``q99``, against the model
    file's ``error_bound``. ``None`` values when no input is that near."""
    if model.critic is None:
        return {"n_near": 0, "max": None, "q999": None, "q99": None}
    a = problem.box.uniform(n, np.random.default_rng([seed, 1]))
    f = np.abs(np.nan_to_num(problem.true_margin(a), nan=np.inf))
    k = f < near
    over = np.abs(model.critic_reward(a[k])) - f[k]
    if not k.any():
        return {"n_near": 0, "max": None, "q999": None, "q99": None}
    return {"n_near": int(k.sum()), "max": float(over.max()), "q999": float(np.quantile(over, 0.999)),
            "q99": float(np.quantile(over, 0.99))}


def lost_reason(sel: Selector, x: np.ndarray, check) -> str:
    """The first of the certificate's checks (`mavguard.selector`, 1-3) that an uncertified input fails."""
    if not check.in_box:
        return "outside_box"
    if check.decision < DEC_GUARD:
        return "svm_invalid"  # the SVM calls it invalid at the measured state
    if float(sel.kernel.decisions64(x, sel.judged.weights(x[sel.states])).min()) < DEC_GUARD:
        return "state_perturbation"  # valid at the measured state, not at every perturbed one (sigma_state)
    if not abs(check.rbar) >= sel.settings.error_bound:
        return "error_bound"  # Theorem 2 at the point: |rbar| below the critic's error bound
    return "path"  # the pair rule on the segment from the anchor


def daemon_selector(model: EnvelopeModel) -> tuple[Selector, bool, dict]:
    """The daemon's selector for ``model``, whether it works in the unit box, and what to report.

    A model of the daemon's own inputs (`mavguard.monitor.INPUTS`: attitude, Euler rates) gets
    exactly the `Selector` that `SetpointFilter` builds from `DaemonConfig().filter` (controls the
    rates, anchor zero rates, state perturbations of the attitude, path certificate). Every other
    problem has no measured state and no input known to be valid (the daemon's fallback), so ours:
    every dimension is a control, in the unit box, with the daemon's settings and ``sigma_alpha``
    of 0.1 in the unit box (the daemon's 0.1 rad/s is in its physical units), the anchor
    `safest_input` and ``path_points = 0`` (Theorem 2 at the point). The anchor is only where the
    line candidates lead: each is certified by its own ``|rbar|``, not by a path from the anchor
    (which a request in another of multimodal's islands could not have), so nothing is assumed
    valid. Without it a request deep in the invalid region has nowhere to go: akmcs_cover seed 0
    left 472 (bar2), 514 (nonconvex), 837 (multimodal), 658 (disjoint4) and 930 (bar10) of the
    1,000 candidates without a target; with it, none on any of them (seeds 0-1 of bar2,
    nonconvex and multimodal, seed 0 of disjoint4 and bar10). More targets are more chances for the
    certificate to be wrong: the truly invalid ones stayed at 0 (bar2, disjoint4, multimodal seed
    0), 20 and 26 (nonconvex) and 1 (bar10), and went 0 -> 6 on multimodal seed 1, whose
    certificate passes 11 of 20,000 uniform inputs that are truly invalid (``certified_uniform``,
    which no anchor changes). The edge look-ahead needs the measured rates and is not part of Table 1.
    """
    config = DaemonConfig().filter
    bound, strict, _ = filter_bounds(model, config)
    settings = selector_settings(config, bound, strict)
    info = {"error_bound": bound, "candidate_bound": strict}
    if tuple(model.box.names) == INPUTS:
        return Selector(model, settings), False, {**info, "anchor": "zero rates", "path_points": settings.path_points}
    unit = _unit_model(model)
    anchor = safest_input(unit)
    settings = dataclasses.replace(settings, path_points=0, sigma_alpha=0.1,
                                   line_candidates=settings.line_candidates if anchor is not None else 0)
    return (Selector(unit, settings, controls=tuple(range(model.box.dim)), anchor=anchor), True,
            {**info, "anchor": None if anchor is None else f"safest of {SAFEST_POOL:,}", "path_points": 0})


SAFEST_POOL = 4096
"""Seeded uniform inputs among which `safest_input` looks."""


def safest_input(model: EnvelopeModel, n: int = SAFEST_POOL, seed: int = TABLE1_SEED) -> np.ndarray | None:
    """Of ``n`` seeded uniform inputs the SVM calls valid, the one the critic puts farthest from
    the boundary (eq. 15's ``argmax |rbar|``); ``None`` without a critic or a valid input."""
    if model.critic is None:
        return None
    a = model.box.uniform(n, np.random.default_rng([seed, 3]))
    valid = model.decision_function(a) >= DEC_GUARD
    if not valid.any():
        return None
    a = a[valid]
    return a[int(np.argmax(np.abs(model.critic_reward(a))))]


def _unit_model(model: EnvelopeModel) -> EnvelopeModel:
    """The same SVM and critic over the normalized box ``[-1, 1]^n`` (where they live anyway), so
    that one ``sigma_alpha`` perturbs every dimension by the same share of its range."""
    box = InputBox(model.box.names, (-1.0,) * model.box.dim, (1.0,) * model.box.dim)
    return dataclasses.replace(model, box=box)  # the sign gate's runs are in these coordinates already
