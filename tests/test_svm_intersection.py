"""An SVM intersection (mavguard.svm_model.SVMIntersection: one SVM per QoI, valid where every part
is) wherever mavguard reads the model's classifier: its decision, the model file (version 3), the
factored kernel and the selector, and the setpoint filter behind the Monitor."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from sklearn.svm import SVC
from test_monitor import attitude, heartbeat, setpoint

from mavguard.errors import ModelFileError
from mavguard.kinematics import body_to_euler_rates
from mavguard.model import EnvelopeModel, SVMIntersection, SVMParams, load_model, model_from_bytes, save_model
from mavguard.model_file import encode
from mavguard.monitor import Decision, Monitor
from mavguard.selector import Selector, SelectorSettings
from mavguard.svm_kernel import DEC_GUARD, FactoredIntersection, FactoredKernel
from training.problems import get_problem
from golden_decisions import MODEL as GOLDEN_MODEL  # the committed fixture, wherever pytest runs from

P_SCALE = np.array([0.3, 1.0, 0.3, 1.0, 0.3, 1.0])
"""The ``p`` part's kernel scale (``p = phi_dot - psi_dot sin(theta)``: no roll, no yaw angle), so a
part with an ARD kernel is among them."""


def _parts(problem, seed: int = 0, n: int = 400):
    """One RBF SVM per QoI of ``problem``, each fitted to the truth's limits on that QoI alone at
    ``n`` seeded inputs, half of them near that QoI's boundary (what the trainer's parts learn)."""
    box, env = problem.box, problem.envelope
    rng = np.random.default_rng(seed)
    parts = []
    for k, qoi in enumerate(env.qois):
        limits = [lim for lim in env.limits if lim.qoi == qoi]
        pool = box.uniform(20 * n, rng)
        margin = np.min([lim.margin(problem.truth(pool)[:, k]) for lim in limits], axis=0)
        a = np.vstack([pool[np.abs(margin) < 0.15][: n // 2], box.uniform(n - n // 2, rng)])
        y = problem.truth(a)[:, k]
        labels = np.where(np.all([lim.margin(y) >= 0 for lim in limits], axis=0), 1, -1)
        scale = P_SCALE if qoi == "p" else None
        x = box.to_unit(a) * (1.0 if scale is None else scale)
        parts.append(SVMParams.from_sklearn(SVC(kernel="rbf", C=100.0, gamma=0.5).fit(x, labels), scale))
    return SVMIntersection(parts, env.qois)


@pytest.fixture(scope="module")
def problem():
    return get_problem("quadrotor")


@pytest.fixture(scope="module")
def model(problem, quadrotor_model):
    """The intersection of three parts on the quadrotor box, with the fixture's critic and error
    statistics (a critic of the truth's ``-|f_hat|``, as the parts learn the truth's limits)."""
    return EnvelopeModel(problem.box, problem.envelope, _parts(problem), quadrotor_model.critic,
                         dict(quadrotor_model.error_stats), {"problem": "quadrotor", "sampler": "test-parts", "seed": 0})


def _split(data: bytes) -> dict:
    (n,) = struct.unpack_from("<Q", data)
    return json.loads(data[8:8 + n])


def _valid_by_every_part(model, a) -> np.ndarray:
    """Each row of ``a`` (physical) valid by every part, each part's own decision."""
    u = model.box.to_unit(np.atleast_2d(a))
    return np.all([part.decision(u) >= 0.0 for part in model.svm.parts], axis=0)


# --- the classifier -------------------------------------------------------------------------------


def test_the_decision_is_the_least_parts_and_every_part_is_the_least_somewhere(model, problem):
    a = problem.box.uniform(4000, np.random.default_rng(1))
    each = np.array([part.decision(problem.box.to_unit(a)) for part in model.svm.parts])
    np.testing.assert_array_equal(model.decision_function(a), each.min(axis=0))
    np.testing.assert_array_equal(model.predict_valid(a), np.all(each >= 0.0, axis=0))
    assert set(np.argmin(each, axis=0).tolist()) == {0, 1, 2}  # a true intersection: no part is idle
    assert np.mean(model.predict_valid(a) == problem.true_valid(a)) > 0.85  # and it learned the envelope
    assert len(model.svm.support_vectors) == sum(len(p.support_vectors) for p in model.svm.parts)


# --- the model file -------------------------------------------------------------------------------


def test_an_intersection_survives_save_and_load_bit_for_bit(model, problem, tmp_path):
    path = save_model(model, tmp_path / "parts.mgm")
    loaded = load_model(path)
    assert isinstance(loaded.svm, SVMIntersection) and loaded.svm.qois == ("p", "phi_dot", "theta_dot")
    for got, want in zip(loaded.svm.parts, model.svm.parts, strict=True):
        assert got.support_vectors.tobytes() == want.support_vectors.tobytes()
        assert got.dual_coef.tobytes() == want.dual_coef.tobytes()
        assert (got.intercept, got.gamma) == (want.intercept, want.gamma)
        np.testing.assert_array_equal(got.scale, want.scale)
    a = problem.box.uniform(2000, np.random.default_rng(2))
    np.testing.assert_array_equal(loaded.decision_function(a), model.decision_function(a))
    assert save_model(loaded, tmp_path / "again.mgm").read_bytes() == path.read_bytes()


def test_an_intersection_is_written_as_version_3_with_one_entry_and_two_arrays_per_part(model, tmp_path):
    data = save_model(model, tmp_path / "parts.mgm").read_bytes()
    header = _split(data)
    assert header["__metadata__"]["format_version"] == "3" and model.format_version == 3
    svm = json.loads(header["__metadata__"]["model"])["svm"]
    assert list(svm) == ["parts"] and [p["qoi"] for p in svm["parts"]] == ["p", "phi_dot", "theta_dot"]
    for part, want in zip(svm["parts"], model.svm.parts, strict=True):
        assert (part["intercept"], part["gamma"]) == (want.intercept, want.gamma)
    assert svm["parts"][0]["scale"] == P_SCALE.tolist()  # the ARD part's scale, and no other's
    assert "scale" not in svm["parts"][1] and "scale" not in svm["parts"][2]
    names = {k for k in header if k.startswith("svm.")}
    assert names == {f"svm.{k}.{a}" for k in range(3) for a in ("support_vectors", "dual_coef")}
    assert header["svm.1.dual_coef"]["shape"] == [len(model.svm.parts[1].dual_coef)]


def test_a_model_with_one_svm_is_still_written_as_version_2_and_the_golden_fixture_resaves_the_same(
        quadrotor_model, tmp_path):
    assert quadrotor_model.format_version == 2
    header = _split(save_model(quadrotor_model, tmp_path / "one.mgm").read_bytes())
    assert header["__metadata__"]["format_version"] == "2" and {"svm.support_vectors", "svm.dual_coef"} <= set(header)
    assert "parts" not in json.loads(header["__metadata__"]["model"])["svm"]
    with open(GOLDEN_MODEL, "rb") as f:
        golden = f.read()
    assert save_model(load_model(GOLDEN_MODEL), tmp_path / "golden.mgm").read_bytes() == golden


@pytest.mark.parametrize("change", ["part 1's dual coefficients missing", "part 2's support vectors missing",
                                    "part 0's dual coefficients one short", "part 1's support vectors of 5 inputs",
                                    "every part's support vectors of 5 inputs", "part 2's scale of 5 numbers",
                                    "a part without its QoI", "one part", "parts not a list"])
def test_a_version_3_file_whose_parts_do_not_fit_is_refused(model, change):
    description, arrays = model.to_parts()
    parts = description["svm"]["parts"]
    if change == "part 1's dual coefficients missing":
        del arrays["svm.1.dual_coef"]
    elif change == "part 2's support vectors missing":
        del arrays["svm.2.support_vectors"]
    elif change == "part 0's dual coefficients one short":
        arrays["svm.0.dual_coef"] = arrays["svm.0.dual_coef"][:-1]
    elif change == "part 1's support vectors of 5 inputs":
        arrays["svm.1.support_vectors"] = arrays["svm.1.support_vectors"][:, :5]
    elif change == "every part's support vectors of 5 inputs":
        for k in range(3):
            arrays[f"svm.{k}.support_vectors"] = arrays[f"svm.{k}.support_vectors"][:, :5]
        del parts[0]["scale"]
    elif change == "part 2's scale of 5 numbers":
        parts[2]["scale"] = [1.0] * 5
    elif change == "a part without its QoI":
        del parts[1]["qoi"]
    elif change == "one part":
        del parts[1:]
    else:
        description["svm"]["parts"] = {"0": parts[0]}
    with pytest.raises(ModelFileError, match="inconsistent contents"):
        model_from_bytes(encode(description, arrays, version=3))


def test_a_file_whose_classifier_is_not_its_versions_is_refused(model, quadrotor_model):
    description, arrays = model.to_parts()
    assert model_from_bytes(encode(description, arrays, version=3)).format_version == 3  # as written: accepted
    with pytest.raises(ModelFileError, match="format version 2; but it holds an SVM intersection"):
        model_from_bytes(encode(description, arrays, version=2))
    with pytest.raises(ModelFileError, match="format version 3; but it holds one SVM"):
        model_from_bytes(encode(*quadrotor_model.to_parts(), version=3))
    with pytest.raises(ModelFileError, match="format version 4; but it holds an SVM intersection"):
        model_from_bytes(encode(description, arrays, version=4))  # 4 is a warped classifier's (tests/test_svm_warp.py)
    with pytest.raises(ValueError, match="version 5"):
        encode(description, arrays, version=5)


# --- the factored kernel and the selector ---------------------------------------------------------


def test_the_selector_factors_every_part_and_keeps_one_svms_kernel(model, quadrotor_model, problem):
    assert type(Selector(quadrotor_model).kernel) is FactoredKernel  # one SVM: the kernel as ever
    sel = Selector(model)
    assert isinstance(sel.kernel, FactoredIntersection) and len(sel.kernel.parts) == 3 and sel.kernel.intercept == 0.0
    rng = np.random.default_rng(3)
    a, s = problem.box.uniform(40, rng), problem.box.uniform(5, rng)
    ua, us = problem.box.to_unit(a), problem.box.to_unit(s)
    full = np.array([[np.r_[si[:3], ai[3:]] for si in s] for ai in a]).reshape(-1, 6)
    want = model.decision_function(full).reshape(40, 5)
    np.testing.assert_allclose(sel.decisions(ua[:, 3:], us[:, :3]), want, rtol=0, atol=1e-10)
    w = sel.kernel.state_weights(us[:, :3])
    assert w.shape == (len(model.svm.support_vectors), 5)
    np.testing.assert_allclose([sel.kernel.decisions64(ai, w) for ai in a], want, rtol=0, atol=1e-10)
    dec32 = sel.kernel.search32(a, w.astype(np.float32)) + sel.kernel.intercept  # float32: the search's ranking
    assert dec32.dtype == np.float32 and dec32.shape == (40, 5)
    np.testing.assert_allclose(dec32, want, rtol=0, atol=1e-3)


@pytest.mark.parametrize("mode, n, floor", [("minimax", 300, 50), ("paper", 600, 20)])
def test_the_selector_checks_as_the_model_decides_and_selects_only_what_every_part_calls_valid(model, problem,
                                                                                            mode, n, floor):
    sel = Selector(model, SelectorSettings(mode=mode, error_bound=model.error_stats["r_err_max"]))
    rng, pick_rng = np.random.default_rng(4), np.random.default_rng(5)
    lo, hi = problem.box.lo, problem.box.hi
    selected = certified = 0
    for i in range(n):
        state = rng.uniform(lo[:3], hi[:3])
        a = np.concatenate([state, rng.uniform(lo[3:], hi[3:]) * (0.4 if i % 2 else 1.0)])
        sel.prepare(state)
        c = sel.check(a)
        assert abs(c.decision - model.decision_function(a[None])[0]) <= DEC_GUARD
        if c.certified:
            certified += 1
            assert _valid_by_every_part(model, a)[0]
            continue
        s = sel.select(a, pick_rng)
        if s.kind != "none":
            selected += 1
            np.testing.assert_array_equal(s.a[:3], state)  # the measured state, controls changed
            assert _valid_by_every_part(model, s.a)[0], (i, s.kind)
    assert selected >= floor and certified >= 10, (selected, certified)  # the checks above ran, not vacuously


# --- the setpoint filter, live --------------------------------------------------------------------


def test_the_monitor_filters_setpoints_with_an_intersection(model):
    rng = np.random.default_rng(6)
    actions = {}
    for roll, pitch in ((0.0, 0.0), (0.5, -0.3), (-0.7, 0.6), (0.2, 0.8)):
        mon = Monitor(model)
        mon.on_message(heartbeat(), 0.0)
        for k in range(50):
            t_s = 0.01 * (k + 1)
            mon.on_message(attitude(10 * (k + 1), roll=roll, pitch=pitch), t_s)
            rates = rng.uniform(-3.5, 3.5, 3) * (0.3 if k % 3 else 1.0)
            (d,) = [o for o in mon.on_message(setpoint(*rates), t_s + 0.001, "offboard") if isinstance(o, Decision)]
            actions[d.action] = actions.get(d.action, 0) + 1
            if d.action not in ("forward", "replace"):
                continue
            sent = rates if d.action == "forward" else [d.setpoint[f"body_{x}_rate"] for x in ("roll", "pitch", "yaw")]
            phi, theta, psi = d.info["attitude"]
            a = np.array([phi, theta, psi, *body_to_euler_rates(phi, theta, *sent)])
            assert _valid_by_every_part(model, a)[0], (roll, pitch, k, d.action, d.reason)
    assert actions.get("forward", 0) >= 20 and actions.get("replace", 0) >= 20, actions


# --- flight refinement ----------------------------------------------------------------------------


@pytest.mark.slow
def test_refine_of_an_intersection_model_refits_one_label_svm_and_says_its_fit_did_not_reproduce(problem, tmp_path):
    """refine re-runs the model's recorded fit and compares its classifier with the model's: an
    intersection is not the re-run's one SVM (a RefineWarning, ``reproduced`` false), and the
    refined model ships the one label SVM that refine fits (training.refine, step 3)."""
    from test_refine import _synthetic_tlog

    from training.flightdata import FlightDataSettings, flight_samples
    from training.refine import RefineSettings, RefineWarning, refine
    from training.samplers import make_sampler
    from training.trainer import TrainConfig, fit

    base = fit(problem, make_sampler("random"), TrainConfig(budget_runs=30, critic_folds=2, pool_size=5000,
                                                             check_size=500), seed=0).model
    model = EnvelopeModel(base.box, base.envelope, _parts(problem), base.critic, base.error_stats, base.meta)
    flights = flight_samples([_synthetic_tlog(tmp_path / "s.tlog")], problem.box,
                             FlightDataSettings(settle_s=0.3, stride_s=0.05))
    with pytest.warns(RefineWarning, match="did not give its SVM back"):
        result = refine(model, problem, flights, RefineSettings(summary_samples=2000))
    assert isinstance(result.model.svm, SVMParams) and result.summary["reproduced"] is False
    assert result.summary["support_vectors"]["before"] == len(model.svm.support_vectors)
    assert load_model(save_model(result.model, tmp_path / "refined.mgm")).format_version == 2
