"""Table 1 with the daemon's own selector (`training.evaluate.table1(selector="daemon")`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavguard.box import InputBox
from mavguard.config import DaemonConfig
from mavguard.monitor import Monitor, MonitorSettings
from mavguard.selector import Selector
from mavguard.svm_kernel import DEC_GUARD
from training.evaluate import SAFEST_POOL, TABLE1_SEED, daemon_selector, safest_input, table1


def test_the_daemon_row_uses_the_selector_the_daemon_builds_from_its_default_config(quadrotor_model):
    selector, unit, info = daemon_selector(quadrotor_model)
    daemon = Monitor(quadrotor_model, MonitorSettings.of(DaemonConfig())).selector
    assert not unit and selector.settings == daemon.settings
    assert np.array_equal(selector.controls, daemon.controls) and np.array_equal(selector.anchor, daemon.anchor)
    assert info["error_bound"] == daemon.settings.error_bound and info["path_points"] == daemon.settings.path_points > 0


def test_daemon_row_counts_each_candidate_once_and_its_targets_are_certified_inputs(quadrotor_model, quadrotor_problem):
    t = table1(quadrotor_model, quadrotor_problem, n=300, selector="daemon")
    assert t["selector"] == "daemon" and t["n"] == 300
    assert sum(t["kinds"].values()) == 300 and t["no_target"] == t["kinds"].get("none", 0)
    assert t["kinds"]["certified"] > 0
    # each truly valid candidate is forwarded or lost for one reason (the fixture certifies no invalid one)
    n_valid = round(t["candidates_truly_valid"] * 300)
    assert sum(t["valid_lost"].values()) + t["kinds"]["certified"] == n_valid
    assert set(t["valid_lost"]) <= {"outside_box", "svm_invalid", "state_perturbation", "error_bound", "path"}
    assert t["valid_unchanged"] == pytest.approx(t["kinds"]["certified"] / n_valid)
    # every target is a request the daemon forwards or a replacement it certified: more often truly valid
    assert t["targets_truly_valid"] > t["candidates_truly_valid"]
    # the same seeded candidates as the paper's row
    paper = table1(quadrotor_model, quadrotor_problem, n=300)
    assert paper["candidates"] == t["candidates"] and paper["candidates_truly_valid"] == t["candidates_truly_valid"]
    assert "selector" not in paper  # the paper row's keys are as they were
    assert table1(quadrotor_model, quadrotor_problem, n=300, selector="daemon") == t  # seeded


def test_boundary_overestimate_is_measured_where_the_truth_is_near_the_boundary(quadrotor_model, quadrotor_problem):
    from training.evaluate import boundary_overestimate

    b = boundary_overestimate(quadrotor_model, quadrotor_problem, n=20_000)
    assert b["n_near"] > 100 and b["max"] >= b["q999"] >= b["q99"]
    assert boundary_overestimate(quadrotor_model, quadrotor_problem, n=20_000) == b  # seeded
    # a narrower band around the boundary holds fewer of the same inputs
    narrow = boundary_overestimate(quadrotor_model, quadrotor_problem, n=20_000, near=0.01)
    assert 0 < narrow["n_near"] < b["n_near"]


def test_an_unknown_table1_selector_is_refused(quadrotor_model, quadrotor_problem):
    with pytest.raises(ValueError, match="selector"):
        table1(quadrotor_model, quadrotor_problem, n=10, selector="nearest")


def test_without_a_fallback_input_the_line_candidates_lead_to_the_safest_input_and_nearly_every_candidate_gets_a_target(
        quadrotor_model, quadrotor_problem):
    """A model of inputs that are not the daemon's (the built-in problems but the quadrotor) has no
    input known to be valid. Its daemon row leads the line candidates to `safest_input`, and each
    target is still certified at its own point (Theorem 2). Without them (line_candidates 0, as
    before) a request far inside the invalid region has nowhere to go."""
    box = quadrotor_model.box
    generic = dataclasses.replace(quadrotor_model, box=InputBox(tuple(f"x{i}" for i in range(box.dim)), box.lo, box.hi))
    sel, unit, info = daemon_selector(generic)
    assert unit and info["path_points"] == sel.settings.path_points == 0 and info["anchor"].startswith("safest of")
    assert sel.settings.line_candidates == DaemonConfig().filter.line_candidates > 0
    # the anchor: SVM-valid, and no valid input of the pool is farther from the boundary by the critic
    unit_model = sel.model
    pool = unit_model.box.uniform(SAFEST_POOL, np.random.default_rng([TABLE1_SEED, 3]))
    pool = pool[unit_model.decision_function(pool) >= DEC_GUARD]
    assert np.array_equal(sel.anchor, safest_input(unit_model)) and unit_model.decision_function(sel.anchor[None])[0] >= DEC_GUARD
    assert np.abs(unit_model.critic_reward(sel.anchor[None]))[0] == np.abs(unit_model.critic_reward(pool)).max()
    t = table1(generic, quadrotor_problem, n=300, selector="daemon")
    assert t["no_target"] <= 15 and t["kinds"].get("closest", 0) > 0
    # the same candidates with no line candidates: many more get no target, and the line
    # candidates' targets are no more often truly invalid (this fixture's critic, with Theorem 2 at
    # the point alone, lets a few invalid inputs through either way)
    old = Selector(unit_model, dataclasses.replace(sel.settings, line_candidates=0), controls=tuple(range(box.dim)))
    rng = np.random.default_rng(TABLE1_SEED)
    lost, invalid = 0, 0
    for v in box.to_unit(quadrotor_problem.box.uniform(300, rng)):
        target = v if old.check(v).certified else old.select(v, rng).a
        lost += target is None
        invalid += target is not None and not quadrotor_problem.true_valid(box.from_unit(target)[None])[0]
    assert lost > 3 * t["no_target"] + 15 and t["targets_invalid"] <= invalid
