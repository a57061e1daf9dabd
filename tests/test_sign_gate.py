"""The sign gate (mavguard.sign_gate): scikit-learn's posterior in plain numpy, its rule, its place
in the model file, and the certificate's use of it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavguard.model import load_model, save_model
from mavguard.selector import Selector, SelectorSettings
from mavguard.sign_gate import SIGN_GATE_K, SIGN_GATE_SURE_K
from training.classifier import qoi_gp
from training.gp_kernels import additive_kernel
from training.problems import get_problem
from training.samplers import make_sampler
from training.trainer import TrainConfig, fit


def _runs(problem, n: int, seed: int, eps: float = 0.05):
    """``n`` uniform runs of ``problem``'s simulator at tolerance ``eps`` (unit inputs, QoIs, tolerances)."""
    rng = np.random.default_rng(seed)
    a = problem.box.uniform(n, rng)
    return problem.box.to_unit(a), problem.run(a, eps, rng).qois, np.full(n, eps)


@pytest.fixture(scope="module")
def quadrotor():
    return get_problem("quadrotor")


@pytest.fixture(scope="module")
def gp(quadrotor):
    """A GP per QoI on 150 noisy uniform quadrotor runs (the trainer's ``gp`` source)."""
    return qoi_gp(*_runs(quadrotor, 150, 0), seed=0)


def test_the_gates_posterior_is_scikit_learns_predict(gp):
    gate = gp.sign_gate()
    x = np.random.default_rng(1).uniform(-1.2, 1.2, (400, 6))  # inside the box and a little out
    mu, sd = gate.posterior(x)
    for j, p in enumerate(gp.gps):
        m, s = p.predict(x, return_std=True)
        np.testing.assert_allclose(mu[:, j], m * gp.sd[j] + gp.mean[j], rtol=0, atol=1e-8 * gp.sd[j])
        np.testing.assert_allclose(sd[:, j], s * gp.sd[j], rtol=0, atol=1e-6 * gp.sd[j])


def test_the_gate_is_sure_where_every_limit_clears_k_sd_of_its_margin(gp, quadrotor):
    env = quadrotor.envelope
    x = np.random.default_rng(2).uniform(-1.0, 1.0, (2000, 6))
    mu = np.stack([p.predict(x) * gp.sd[j] + gp.mean[j] for j, p in enumerate(gp.gps)], axis=1)
    sd = np.stack([p.predict(x, return_std=True)[1] * gp.sd[j] for j, p in enumerate(gp.gps)], axis=1)
    for k in (0.0, 2.0, 5.0):
        gate = dataclasses.replace(gp.sign_gate(k), envelope=env)
        want = np.ones(len(x), bool)
        for i, lim in enumerate(env.limits):
            j = env.qois.index(lim.qoi)
            want &= env.margins(mu)[:, i] - k * sd[:, j] / lim.s >= 0.0
        np.testing.assert_array_equal(gate.sure_valid(x), want)
    sure = [dataclasses.replace(gp.sign_gate(k), envelope=env).sure_valid(x).mean() for k in (0.0, 2.0, 5.0)]
    assert sure[0] > sure[1] > sure[2] > 0.0  # each sd asked for refuses more


def test_a_gate_of_the_logs_or_of_another_kernel_is_refused(quadrotor):
    x, q, e = _runs(quadrotor, 40, 3)
    with pytest.raises(ValueError, match="logs"):
        qoi_gp(x, np.abs(q) + 1.0, e, seed=0, log=np.ones(3, bool)).sign_gate()
    with pytest.raises(ValueError, match=r"constant \* RBF \+ white"):
        qoi_gp(x, q, e, seed=0, kernel=additive_kernel).sign_gate()


def test_the_gate_survives_the_model_file_and_a_file_without_one_loads_as_before(quadrotor_model, gp, tmp_path):
    plain = save_model(quadrotor_model, tmp_path / "plain.mgm")
    assert load_model(plain).gate is None
    gated = dataclasses.replace(quadrotor_model, gate=gp.sign_gate(k=3.0, sure_k=7.0))  # not the defaults: the file keeps its own
    back = load_model(save_model(gated, tmp_path / "gated.mgm"))
    a = quadrotor_model.box.uniform(500, np.random.default_rng(4))
    np.testing.assert_array_equal(back.sure_valid(a), gated.sure_valid(a))
    assert back.gate.k == 3.0 and back.gate.sure_k == 7.0 and 0.0 < back.sure_valid(a).mean() < 1.0
    assert quadrotor_model.sure_valid(a).all()  # no gate: nothing refused by it
    header, arrays = gated.to_parts()
    del header["gate"]["sure_k"]  # as a file written before it: the bound is asked everywhere
    assert type(quadrotor_model).from_parts(header, arrays).gate.sure_k is None


def test_a_gate_sure_by_less_than_its_k_is_refused(gp):
    with pytest.raises(ValueError, match="sure_k"):
        gp.sign_gate(k=4.0, sure_k=3.0)


def test_where_the_gate_is_sure_by_its_sure_k_the_critics_bound_is_not_asked(quadrotor_model, gp):
    """Certified: what the bound and the gate at k certify, and what the gate alone at sure_k does
    with the bound at 0; no more."""
    a = quadrotor_model.box.uniform(600, np.random.default_rng(10))

    def certified(k, sure_k, bound):
        model = dataclasses.replace(quadrotor_model, gate=gp.sign_gate(k, sure_k))
        sel = Selector(model, SelectorSettings(error_bound=bound, candidate_bound=bound))
        return np.array([sel.check(v).certified for v in a])

    strict, alone, both = certified(4.0, None, 0.05), certified(8.0, None, 0.0), certified(4.0, 8.0, 0.05)
    np.testing.assert_array_equal(both, strict | alone)
    assert (alone & ~strict).any() and (strict & ~alone).any()  # each certifies some the other does not


def test_where_no_candidate_clears_the_bound_a_replacement_the_gate_is_sure_of_by_sure_k_is_sent(quadrotor_model, gp):
    """A bound nothing clears: without sure_k nothing is sent, with it a replacement the SVM calls
    valid and the gate is sure of by sure_k; a pick that clears the bound is as before."""
    a = quadrotor_model.box.uniform(40, np.random.default_rng(11))

    def selections(sure_k, bound):
        sel = Selector(dataclasses.replace(quadrotor_model, gate=gp.sign_gate(4.0, sure_k)),
                       SelectorSettings(error_bound=bound, candidate_bound=bound))
        rng = np.random.default_rng(12)
        return [sel.select(v, rng) for v in a]

    def picks(sure_k, bound):
        return [s.a for s in selections(sure_k, bound)]

    assert all(p is None for p in picks(None, 1e6))
    chosen = [s for s in selections(8.0, 1e6) if s.a is not None]
    sent = np.array([s.a for s in chosen])
    assert len(sent) > 0
    rbar = quadrotor_model.critic_reward(sent)  # the selection reports the critic at what it sends
    np.testing.assert_allclose([s.rbar for s in chosen], rbar, rtol=1e-9, atol=1e-9)
    gated = dataclasses.replace(quadrotor_model, gate=gp.sign_gate(4.0))
    assert gated.sure_valid(sent, 8.0).all() and (gated.decision_function(sent) >= 0.0).all()
    before, after = picks(None, 0.05), picks(8.0, 0.05)
    assert sum(p is not None for p in before) > 0
    assert all(b is None or np.array_equal(b, c) for b, c in zip(before, after))  # what cleared the bound is kept


def test_the_certificate_is_the_old_one_and_the_gate(quadrotor_model, quadrotor):
    """A request is certified with the gate exactly where it was without it and the gate is sure;
    a replacement the selector picks is one the gate is sure of. (A gate on 30 runs: on 150 it is
    sure of every input this model's critic vouches for.)"""
    s = SelectorSettings(error_bound=0.05, candidate_bound=0.05)
    gated = dataclasses.replace(quadrotor_model, gate=qoi_gp(*_runs(quadrotor, 30, 9), seed=0).sign_gate())
    old, new = Selector(quadrotor_model, s), Selector(gated, s)
    a = quadrotor_model.box.uniform(600, np.random.default_rng(5))
    before = np.array([old.check(v).certified for v in a])
    after = np.array([new.check(v).certified for v in a])
    np.testing.assert_array_equal(after, before & gated.sure_valid(a))
    assert before.sum() > after.sum() > 0  # the gate refuses some of what the critic vouched for, not all
    rng = np.random.default_rng(6)
    picked = [new.select(v, rng).a for v in a[~after][:60]]
    picked = np.array([p for p in picked if p is not None])
    assert len(picked) > 0 and gated.sure_valid(picked).all()


def test_a_gate_sure_of_nothing_leaves_nothing_certified_and_nothing_to_send(quadrotor_model, gp):
    sel = Selector(dataclasses.replace(quadrotor_model, gate=gp.sign_gate(k=1e9)), SelectorSettings(error_bound=0.05))
    a = quadrotor_model.box.uniform(50, np.random.default_rng(7))
    rng = np.random.default_rng(8)
    assert not any(sel.check(v).certified for v in a)
    assert all(sel.select(v, rng).a is None for v in a)


def test_fit_ships_a_gate_on_its_runs_unless_told_not_to():
    bar2 = get_problem("bar2")
    config = TrainConfig(budget_runs=30, pool_size=5000, check_size=500)
    res = fit(bar2, make_sampler("random"), config, seed=0)
    gate = res.model.gate
    assert gate is not None and res.model.meta["sign_gate"] == {"k": SIGN_GATE_K, "sure_k": SIGN_GATE_SURE_K, "runs": 30,
                                                                 "source": "gp"}
    assert gate.sure_k == SIGN_GATE_SURE_K
    np.testing.assert_array_equal(np.sort(gate.inputs, axis=0), np.sort(np.asarray(res.history.x_unit), axis=0))
    off = fit(bar2, make_sampler("random"), dataclasses.replace(config, sign_gate=False), seed=0).model
    assert off.gate is None and off.meta["sign_gate"] is None
    np.testing.assert_array_equal(off.svm.support_vectors, res.model.svm.support_vectors)  # the gate changes nothing else


def test_a_gate_on_more_runs_than_its_cap_takes_a_seeded_subset_of_them(monkeypatch):
    import training.trainer as trainer

    monkeypatch.setattr(trainer, "SIGN_GATE_MAX_RUNS", 20)
    res = fit(get_problem("bar2"), make_sampler("random"), TrainConfig(budget_runs=30, pool_size=5000, check_size=500), seed=0)
    gate, runs = res.model.gate, np.asarray(res.history.x_unit)
    assert gate.inputs.shape == (20, 2) and res.model.meta["sign_gate"]["runs"] == 20
    assert all(np.any(np.all(runs == x, axis=1)) for x in gate.inputs)  # each one of the runs


def test_a_file_whose_gate_has_another_kernel_is_refused(quadrotor_model, gp):
    from mavguard.errors import ModelFileError
    from mavguard.model import EnvelopeModel

    header, arrays = dataclasses.replace(quadrotor_model, gate=gp.sign_gate()).to_parts()
    header["gate"]["kernel"] = "Matern"
    with pytest.raises(ModelFileError, match="Matern"):
        EnvelopeModel.from_parts(header, arrays)
