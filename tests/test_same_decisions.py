"""The same decisions on the same inputs: the seeded reference streams of
``tests/golden_decisions.py`` (the selector's 16,000 requests, a lockstep flight's decision log)
give exactly the recorded records. A restructuring must leave them as they are; a change meant to
change decisions re-records them (``python tests/golden_decisions.py --write``) and says so."""

from __future__ import annotations

import pytest

from mavguard.model import load_model
import golden_decisions as golden


@pytest.fixture(scope="module")
def golden_model():
    return load_model(golden.MODEL)


def _first_difference(got, want):
    assert len(got) == len(want), f"{len(got)} records, the reference has {len(want)}"
    for i, (g, w) in enumerate(zip(got, want)):
        assert g == w, f"record {i} differs:\n got  {g}\n want {w}"


def test_the_selector_decides_the_seeded_requests_as_recorded(golden_model):
    want = golden.read(golden.GOLDEN / "selector.jsonl.gz")
    assert sum(not r["certified"] and r["kind"] != "none" for r in want) > 5000  # the search is exercised
    _first_difference(golden.selector_records(golden_model), want)


@pytest.mark.integration
@pytest.mark.slow
def test_the_lockstep_flight_gives_the_recorded_decision_log(golden_model, tmp_path):
    want = golden.read(golden.GOLDEN / "lockstep.jsonl.gz")
    actions = {r.get("action") for r in want if r["event"] == "decision"}
    assert {"forward", "replace", "fallback"} <= actions
    _first_difference(golden.lockstep_records(golden_model, tmp_path), want)
