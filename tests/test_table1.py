"""Table 1 with the daemon's own selector (`training.evaluate.table1(selector="daemon")`)."""

from __future__ import annotations

import numpy as np
import pytest

from mavguard.config import DaemonConfig
from mavguard.monitor import Monitor, MonitorSettings
from training.evaluate import daemon_selector, table1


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
