"""The bench's comparison of the default sampler with every other at equal total cost.

The paper's stated goal is accuracy at lower simulation cost, and the sampler that wins at a run
budget can lose once the cost of its runs is counted: an adaptive sampler spends what its tolerance
rule asks. So, besides each sampler at the problem's run budget, the bench fits every other sampler
(and `gp_reference`) once more, seed for seed, stopped at the default's mean final cost ``C`` under
``monte_carlo`` (`equal_cost_cells`), and `compare` sets the two beside the default's own cells.

Such a cell's run budget is the one at which the sampler's cost on that seed would be ``C`` at its
mean cost a run (``C`` runs for one that runs everything at sigma0), and for an adaptive sampler no
less than its own final budget, so that a sampler that plans a share of its run budget (AK-MCS's
cover design) plans for about what it is given; the cost budget then stops it at ``C``. Its
shipped model is measured like any other cell's: the curves of a final-budget cell are the loop's
label SVM, not what the trainer ships, so they cannot stand in for it.
"""

from __future__ import annotations

import numpy as np

from .bench import REFERENCE, Cell, mean_sd


def _final(cells: list[dict]) -> list[dict]:
    return [c for c in cells if c.get("cost_budget") is None]


def _group(cells: list[dict], problem: str, sampler: str, noise: float) -> list[dict]:
    return [c for c in cells if (c["problem"], c["sampler"], c["noise"]) == (problem, sampler, noise)]


def _cases(cells: list[dict], default: str):
    """Each (problem, sigma0) the default ran at: its final-budget cells, their mean cost C and the
    other samplers run there (at their final budget, at equal cost or both)."""
    finals = _final(cells)
    for problem, noise in sorted({(c["problem"], c["noise"]) for c in finals if c["sampler"] == default}):
        mine = _group(finals, problem, default, noise)
        cost = round(float(np.mean([c["cost_monte_carlo"] for c in mine])), 1)
        others = sorted({c["sampler"] for c in cells if (c["problem"], c["noise"]) == (problem, noise)} - {default})
        yield problem, noise, mine, cost, others


def equal_cost_cells(cells: list[dict], default: str) -> list[Cell]:
    """The cells that fit each other sampler at the default's mean final monte_carlo cost, seed for
    seed with the default's (none if the default was not run)."""
    finals = _final(cells)
    out = []
    for problem, noise, mine, cost, others in _cases(finals, default):
        seeds = sorted(c["seed"] for c in mine)
        for smp in others:
            theirs = {c["seed"]: c for c in _group(finals, problem, smp, noise)}
            budget = next(iter(theirs.values()))["budget"]
            fixed = all(abs(c["cost_monte_carlo"] - c["runs"]) < 1e-9 for c in theirs.values())  # every run at sigma0
            for s in seeds:
                if s not in theirs:
                    continue
                own = theirs[s]["cost_monte_carlo"]  # this seed's: the seeds' costs spread
                # REFERENCE and random: C runs. An adaptive sampler: the runs C buys at this seed's
                # mean cost a run, but never fewer than its final budget: its first runs (before its
                # critic or regression) cost less than its mean, so fewer can stop it short of C.
                runs = max(2, int(round(cost))) if fixed else max(budget, int(np.ceil(budget * cost / own)))
                out.append(Cell(problem, smp, s, runs, noise, bool(theirs[s].get("small")), cost_budget=cost))
    return out


def compare(cells: list[dict], default: str) -> list[dict]:
    """One row per (problem, sigma0, other sampler): the default's mean misclassification beside the
    other's at its final budget and at the default's cost, and whether the default is at least as
    good at each (``None`` where that cell was not run)."""
    finals, equal = _final(cells), [c for c in cells if c.get("cost_budget") is not None]
    rows = []
    for problem, noise, mine, cost, others in _cases(cells, default):
        d_m, d_sd = mean_sd([c["misclassification"] for c in mine])
        for smp in others:
            f = _group(finals, problem, smp, noise)
            e = [c for c in _group(equal, problem, smp, noise) if round(c["cost_budget"], 6) == round(cost, 6)]
            f_m, f_sd = mean_sd([c["misclassification"] for c in f])
            e_m, e_sd = mean_sd([c["misclassification"] for c in e])
            rows.append({"problem": problem, "noise": noise, "sampler": smp, "default_sampler": default,
                         "default_seeds": len(mine), "default_misclassification_mean": d_m,
                         "default_misclassification_sd": d_sd, "default_cost_monte_carlo_mean": cost,
                         "final_seeds": len(f), "final_misclassification_mean": f_m, "final_misclassification_sd": f_sd,
                         "final_cost_monte_carlo_mean": mean_sd([c["cost_monte_carlo"] for c in f])[0],
                         "equal_cost_seeds": len(e), "equal_cost_misclassification_mean": e_m,
                         "equal_cost_misclassification_sd": e_sd,
                         "equal_cost_runs_mean": mean_sd([c["runs"] for c in e])[0],
                         "equal_cost_cost_monte_carlo_mean": mean_sd([c["cost_monte_carlo"] for c in e])[0],
                         "default_as_good_final": None if f_m is None else d_m <= f_m,
                         "default_as_good_equal_cost": None if e_m is None else d_m <= e_m})
    return rows


def _pct_sd(m, sd) -> str:
    return "–" if m is None else f"{100 * m:.2f}" + ("" if not sd else f" ± {100 * sd:.2f}")


def _verdict(ok) -> str:
    return "–" if ok is None else ("yes" if ok else "**no**")


def markdown(rows: list[dict], default: str) -> str:
    """summary.md's section: where the default is at least as good, and where it is not."""
    head = (f"\n## The default (`{default}`) against every other sampler, at the final budget and at equal cost\n\n"
            f"Misclassification % (mean ± sd over the seeds). At equal cost: each other sampler fitted again, seed for "
            f"seed, and stopped at the default's mean final cost C (monte_carlo), its run budget scaled so that its own "
            f"mean cost would be C; `{REFERENCE}` gets C runs. \"as good\": the default's mean is at or below the "
            f"other's; **no** marks where it is not.\n")
    if not rows:
        return head + f"\nNot measured: `{default}` was not among the samplers run.\n"
    out = [head, "| problem | sigma0 | sampler | default % | default cost C | sampler at its final budget % (cost) | "
           "as good? | sampler at cost C: runs, cost | % | as good? |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f_cost = r["final_cost_monte_carlo_mean"]
        at_c = ("–" if r["equal_cost_runs_mean"] is None
                else f"{r['equal_cost_runs_mean']:.0f}, {r['equal_cost_cost_monte_carlo_mean']:.1f}")
        out.append(f"| {r['problem']} | {r['noise']:g} | {r['sampler']} | "
                   f"{_pct_sd(r['default_misclassification_mean'], r['default_misclassification_sd'])} | "
                   f"{r['default_cost_monte_carlo_mean']:.1f} | "
                   f"{_pct_sd(r['final_misclassification_mean'], r['final_misclassification_sd'])} "
                   f"({'–' if f_cost is None else f'{f_cost:.1f}'}) | {_verdict(r['default_as_good_final'])} | {at_c} | "
                   f"{_pct_sd(r['equal_cost_misclassification_mean'], r['equal_cost_misclassification_sd'])} | "
                   f"{_verdict(r['default_as_good_equal_cost'])} |")
    return "\n".join(out) + "\n"
