"""mavguard-train refine: real runs from flight logs, and a refit that moves toward the vehicle."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from sitl_logs import exploration_scenario, merged_tlog, saturated_truth_valid
from test_flightlog import write_tlog

from training.cli import main
from training.flightdata import FlightDataSettings, flight_samples


def _synthetic_tlog(path, cmd=(3.0, 0.5, -1.0), measured=(2.0, 0.5, -1.0), roll=0.2, pitch=-0.1):
    """1 s disarmed, then 2 s armed: rate setpoints ``cmd`` at 50 Hz from 0.5 s, ATTITUDE at 100 Hz
    whose gyro reads ``measured`` (a vehicle that flies less than it is told)."""
    from pymavlink.dialects.v20 import common as mavlink

    veh, comp = mavlink.MAVLink(None, srcSystem=1, srcComponent=1), mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    rec = []
    for k in range(300):
        t = k * 0.01
        if k % 100 == 0:
            rec.append((t, veh.heartbeat_encode(2, 12, 128 if t >= 1.0 else 0, 0, 4).pack(veh)))
        if t >= 0.5 and k % 2 == 0:
            rec.append((t, comp.set_attitude_target_encode(int(t * 1000), 1, 1, 128, [1, 0, 0, 0], *cmd, 0.5).pack(comp)))
        rec.append((t, veh.attitude_encode(int(t * 1000), roll, pitch, 0.3, *measured).pack(veh)))
    write_tlog(path, rec)
    return path


def test_a_settled_rate_setpoint_is_the_input_and_the_gyro_the_qois(quadrotor_problem, tmp_path):
    from mavguard.kinematics import body_to_euler_rates

    log = _synthetic_tlog(tmp_path / "s.tlog")
    fl = flight_samples([log], quadrotor_problem.box, FlightDataSettings(settle_s=0.3, stride_s=0.05))
    # armed from 1.0 s; the setpoint held since 0.5 s is settled by then: 1.0 .. 2.99 s, one per 0.05 s
    assert len(fl) == 40 and fl.t_s[0] == pytest.approx(1.0) and np.all(np.diff(fl.t_s) >= 0.05 - 1e-9)
    cmd_euler = body_to_euler_rates(0.2, -0.1, 3.0, 0.5, -1.0)
    meas_euler = body_to_euler_rates(0.2, -0.1, 2.0, 0.5, -1.0)
    np.testing.assert_allclose(fl.a[0], [0.2, -0.1, 0.3, *cmd_euler])
    np.testing.assert_allclose(fl.qois[0], [2.0, meas_euler[0], meas_euler[1]])
    assert np.all(fl.sigma == FlightDataSettings().min_sigma)  # a noise-free log: the floor
    assert fl.logs[0]["rate_setpoints"] == 125 and fl.logs[0]["samples"] == 40


def test_a_setpoint_not_yet_settled_gives_no_sample(quadrotor_problem, tmp_path):
    log = _synthetic_tlog(tmp_path / "s.tlog")
    fl = flight_samples([log], quadrotor_problem.box, FlightDataSettings(settle_s=2.6))
    assert len(fl) == 0  # held since 0.5 s, settled at 3.1 s: after the log ends
    fl = flight_samples([log], quadrotor_problem.box, FlightDataSettings(settle_s=2.0))
    assert fl.t_s[0] == pytest.approx(2.5)


def test_refine_never_writes_over_the_model_it_refines(quadrotor_model_file, tmp_path, capsys):
    log = _synthetic_tlog(tmp_path / "s.tlog")
    assert main(["refine", str(quadrotor_model_file), str(log), "--out", str(quadrotor_model_file)]) == 2
    assert "never written over" in capsys.readouterr().err


def test_refine_of_a_log_without_rate_setpoints_says_what_it_needs(quadrotor_model_file, tmp_path, capsys):
    from pymavlink.dialects.v20 import common as mavlink

    veh = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    log = tmp_path / "hover.tlog"
    write_tlog(log, [(k * 0.01, veh.attitude_encode(k * 10, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(veh)) for k in range(100)])
    assert main(["refine", str(quadrotor_model_file), str(log), "--out", str(tmp_path / "m2.mgm")]) == 2
    err = capsys.readouterr().err
    assert "SET_ATTITUDE_TARGET" in err and "Traceback" not in err


@pytest.mark.integration
@pytest.mark.slow
def test_refine_on_a_saturating_vehicle_moves_the_boundary_toward_its_truth(quadrotor_problem, tmp_path, capsys):
    """A vehicle whose rate loop saturates at 2 rad/s (sitl_mock's ``rate_limit_rad_s``) flies fast
    rate commands at many attitudes; the built-in problem assumes it flies them as commanded. The
    refined model must misclassify less against the vehicle's own truth, in the flown region and
    over the whole box."""
    from mavguard.model import load_model, save_model
    from training.problems import get_problem
    from training.samplers import make_sampler
    from training.trainer import TrainConfig, fit

    problem = get_problem("quadrotor")
    base = fit(problem, make_sampler("random"), TrainConfig(budget_runs=150, critic_folds=2), seed=0).model
    base = dataclasses.replace(base, gate=dataclasses.replace(base.gate, k=3.0))  # a file whose k is not today's default
    save_model(base, tmp_path / "base.mgm")
    log = merged_tlog(exploration_scenario(tmp_path / "explore.yaml", seed=1, duration_s=60.0), tmp_path, seed=1)
    assert main(["refine", str(tmp_path / "base.mgm"), str(log), "--out", str(tmp_path / "refined.mgm"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))
    old, new = load_model(tmp_path / "base.mgm"), load_model(tmp_path / "refined.mgm")
    assert doc["reproduced"] is True and doc["flight_samples"] > 150 and new.meta["refined"]["logs"] == ["merged.tlog"]
    assert new.gate.k == 3.0 and len(new.gate.inputs) > len(old.gate.inputs)  # its own k, on the refined runs

    fl = flight_samples([log], problem.box)
    rng = np.random.default_rng(5)
    x = problem.box.to_unit(fl.a)
    flown = problem.box.from_unit(np.clip(np.repeat(x, 10, 0) + 0.05 * rng.standard_normal((10 * len(x), 6)), -1, 1))
    box = problem.test_set[:4000]
    truth_flown, truth_box = saturated_truth_valid(problem.envelope, flown), saturated_truth_valid(problem.envelope, box)
    mis = {name: (float(np.mean(m.predict_valid(flown) != truth_flown)), float(np.mean(m.predict_valid(box) != truth_box)))
           for name, m in (("before", old), ("after", new))}
    print(f"misclassification against the saturating vehicle's truth, flown region / box: "
          f"before {mis['before'][0]:.3f} / {mis['before'][1]:.3f}, after {mis['after'][0]:.3f} / {mis['after'][1]:.3f}")
    assert mis["after"][0] < 0.5 * mis["before"][0]
    assert mis["after"][1] < mis["before"][1]
    assert doc["flown_changed_share"] > 0.2 and 0 < doc["box_changed_share"] < 0.5
    assert math.isfinite(new.error_stats["mean_weighted_err"]) and new.error_stats["flight"]["n"] == doc["flight_samples"]
