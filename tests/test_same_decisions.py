"""The same decisions on the same inputs: the seeded reference streams of
``tests/golden_decisions.py`` (the selector's 16,000 requests, a lockstep flight's decision log)
give the recorded records: the lockstep log exactly; the selector's every choice exactly and its
numbers up to the last bits a CPU's own BLAS kernels give them (`_same_record`). A restructuring must leave them as they are; a change meant to
change decisions re-records them (``python tests/golden_decisions.py --write``) and says so."""

from __future__ import annotations

import numpy as np
import pytest

from mavguard.model import load_model
import golden_decisions as golden


@pytest.fixture(scope="module")
def golden_model():
    return load_model(golden.MODEL)


FLOAT32_FIELDS = ("worst_case",)
"""The minimax search's score: float32 sums (`FactoredKernel.search32`, a BLAS sgemm) whose last bits
depend on the CPU's kernel. On an AMD EPYC (OpenBLAS's Haswell kernels) 8,187 of the 16,000 recorded
scores differ by up to 0.052, 2.0e-7 of the model's sum of |dual coefficients| (254,557); every
choice they led to (kind, input, distance, candidates) is the recorded one."""
FLOAT32_REL = 8 * float(np.finfo(np.float32).eps)
"""Float32 rounding of a sum, against the sum of |terms| (bounded here by the |dual coefficients|):
the inputs, the exponentials and the additions each round at ``eps32``."""
LAST_DIGIT = 1.5e-9
"""The records round every float64 to 9 decimals (`golden_decisions._r`): a value that moves in its
15th digit between CPUs (the same BLAS call, another kernel) can flip the 9th. 4 of 16,000 do on
that AMD machine, in ``decision``."""


def _same_record(g: dict, w: dict, f32_tol: float) -> bool:
    if g.keys() != w.keys():
        return False
    for k, want in w.items():
        got = g[k]
        if isinstance(want, float) and isinstance(got, float):
            if abs(got - want) > (f32_tol if k in FLOAT32_FIELDS else LAST_DIGIT):
                return False
        elif isinstance(want, list) and isinstance(got, list):
            if len(got) != len(want) or any(abs(x - y) > LAST_DIGIT if isinstance(y, float) and isinstance(x, float) else x != y
                                            for x, y in zip(got, want)):
                return False
        elif got != want:  # kinds, flags, counts, non-finite values: exactly
            return False
    return True


def _first_difference(got, want, same=lambda g, w: g == w):
    """Record by record: ``same(got, want)`` for each (exactly equal unless told otherwise)."""
    assert len(got) == len(want), f"{len(got)} records, the reference has {len(want)}"
    for i, (g, w) in enumerate(zip(got, want)):
        assert same(g, w), f"record {i} differs:\n got  {g}\n want {w}"


def test_the_selector_decides_the_seeded_requests_as_recorded(golden_model):
    want = golden.read(golden.GOLDEN / "selector.jsonl.gz")
    assert sum(not r["certified"] and r["kind"] != "none" for r in want) > 5000  # the search is exercised
    f32_tol = FLOAT32_REL * float(np.abs(golden_model.svm.dual_coef).sum())  # 0.243 for the committed model
    _first_difference(golden.selector_records(golden_model), want, lambda g, w: _same_record(g, w, f32_tol))


@pytest.mark.integration
@pytest.mark.slow
def test_the_lockstep_flight_gives_the_recorded_decision_log(golden_model, tmp_path):
    want = golden.read(golden.GOLDEN / "lockstep.jsonl.gz")
    actions = {r.get("action") for r in want if r["event"] == "decision"}
    assert {"forward", "replace", "fallback"} <= actions
    _first_difference(golden.lockstep_records(golden_model, tmp_path), want)


def test_the_comparison_takes_the_cpus_last_bits_and_nothing_more():
    w = {"i": 3, "kind": "closest", "a": [0.1, -0.2], "decision": -1.25, "worst_case": -0.5, "certified": False, "rbar": "nan"}
    assert _same_record(dict(w), w, 0.1)
    assert _same_record({**w, "decision": -1.25 + 1e-9, "worst_case": -0.45, "a": [0.1 + 1e-9, -0.2]}, w, 0.1)
    for changed in ({"kind": "request"}, {"certified": True}, {"rbar": -0.3}, {"decision": -1.25 + 1e-8},
                    {"worst_case": -0.35}, {"a": [0.1, -0.2 + 1e-8]}, {"a": [0.1]}, {"i": 4}):
        assert not _same_record({**w, **changed}, w, 0.1), changed
    assert not _same_record({k: v for k, v in w.items() if k != "rbar"}, w, 0.1)
