"""``mavguard-train refine``: the paper's continual update (Section VI) made safe for flight.

The paper updates the classifier and the critic online "with new, real-time information rather
than solely simulation data". Ours does that offline, into a new model file for review; the daemon
never changes its model in flight. ``refine(model, problem, flights)``:

1. rebuilds the model's simulation training set: the recorded fit is re-run (same problem, sampler,
   seed and training config; every run is seeded, so the runs are the same), or, for a model
   without a reproducible fit, ``sim_runs`` uniform runs of the problem's simulator at ``eps_ref``;
2. adds the real runs from the logs (`training.flightdata`): where the vehicle flew, its answers
   supersede the simulator's -- a simulation run within ``supersede_radius`` (normalized input
   space) of a real one is left out, as the two disagree exactly where the model was wrong;
3. refits the classifier by the trainer's recipe (`training.svm.fit_svm`, each run weighted by the
   chance that its label is wrong: a simulation run by its tolerance, a real one by its measured
   noise) and the critic by the shipped critic's (`training.trainer`), and recomputes the
   detector's error statistics from held-out (K-fold) errors as the trainer does. The refit is one
   label SVM whatever the model shipped: a model with an SVM intersection (one SVM per QoI,
   `mavguard.svm_model.SVMIntersection`) is refined into a model with one SVM;
4. summarizes the change: the share of the box whose class changed (and of the flown region), the
   error statistics before and after, the old and new critic's error on the flight data.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, fields, is_dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from mavguard.errors import ConfigError
from mavguard.model import EnvelopeModel, SVMIntersection

from .algorithm1 import History, TrainConfig, reward_of
from .flightdata import FlightDataSettings, FlightSamples, check_quadrotor
from .problem import Problem
from .samplers import SAMPLERS, make_sampler
from .svm import ConstantClassifier, fit_svm, label_flip_prob, svm_params
from .trainer import (_critic_rewards, _fit_critic, attach_sign_gate, critic_error_stats, cross_validated_rewards,
                      error_stats, fit, one_blas_thread)

#: error statistics compared before and after in the summary
STAT_KEYS = ("n", "mean_err", "sigma_err", "q95_err", "r_err_max", "mean_weighted_err")


class RefineWarning(UserWarning):
    """A refine that is usable but not what was asked (e.g. the fit did not reproduce exactly)."""


@dataclass(frozen=True)
class RefineSettings:
    """How real runs join the simulation runs."""

    supersede_radius: float = 0.1
    """simulation runs this close (normalized input space) to a real run are left out"""
    sim_runs: int | None = None
    """uniform simulation runs when the model's fit cannot be re-run (default: the model's run count)"""
    seed: int = 0
    """seed of those runs, of the critic's refit and of the summary's samples"""
    summary_samples: int = 10_000
    """uniform inputs the share of the box whose class changed is measured on"""
    flown_jitter: float = 0.05
    """the flown region: each real input jittered by this (normalized), 20 times"""
    flight: FlightDataSettings = field(default_factory=FlightDataSettings)
    threads: int = 1
    """threads for the re-run fit's fits after its runs (`training.trainer.fit`); the result does not depend on it"""


@dataclass
class SimulationRuns:
    """The simulation training set: normalized inputs, QoIs, tolerances, and where it came from."""

    x_unit: np.ndarray
    qois: np.ndarray
    eps: np.ndarray
    source: str
    reproduced: bool | None = None
    """whether the re-run fit gave the model's own SVM back (``None``: not a re-run)"""


@dataclass
class RefineResult:
    """The new model and the summary of how it differs from the old one."""

    model: EnvelopeModel
    summary: dict


def train_config_of(meta: dict) -> TrainConfig:
    """The `TrainConfig` recorded in a model's metadata (unknown keys ignored)."""
    return _dataclass_of(TrainConfig, dict(meta.get("train_config") or {}))


def _dataclass_of(cls, raw: dict):
    """``cls`` from its JSON form: nested config dataclasses (svm, sac, regression_svm) rebuilt
    from their dicts, lists back to tuples where the default is one, unknown keys ignored."""
    default = cls()
    kw = {}
    for f in fields(cls):
        if f.name not in raw:
            continue
        value, current = raw[f.name], getattr(default, f.name)
        if isinstance(value, dict) and is_dataclass(current):
            value = _dataclass_of(type(current), value)
        elif isinstance(value, list) and isinstance(current, tuple):
            value = tuple(value)
        kw[f.name] = value
    return cls(**kw)


def simulation_runs(model: EnvelopeModel, problem: Problem, settings: RefineSettings = RefineSettings()) -> SimulationRuns:
    """The model's simulation training set, re-run (see the module docstring)."""
    meta = model.meta
    name = meta.get("sampler")
    if name in SAMPLERS and "train_config" in meta and "seed" in meta:
        config = train_config_of(meta)
        result = fit(problem, make_sampler(name), config, seed=int(meta["seed"]), threads=settings.threads)
        X, _, E, _ = result.history.arrays()
        same = _same_svm(result.model.svm, model.svm)
        if not same:
            warnings.warn(f"re-running the model's fit ({name}, seed {meta['seed']}) did not give its SVM back: the "
                          "refined model starts from a different simulation training set", RefineWarning, stacklevel=2)
        return SimulationRuns(X, np.asarray(result.history.qois, float), E,
                              f"re-run fit: {name}, seed {meta['seed']}, {len(X)} runs", same)
    n = settings.sim_runs or int(meta.get("runs") or 300)
    eps_ref = float(meta.get("eps_ref", 0.05))
    rng = np.random.default_rng([settings.seed, 3])
    a = problem.box.uniform(n, rng)
    res = problem.run(a, np.full(n, eps_ref), rng)
    return SimulationRuns(problem.box.to_unit(a), np.asarray(res.qois, float), np.full(n, eps_ref),
                          f"{n} uniform runs at eps {eps_ref:g} (the model's fit cannot be re-run: sampler {name!r})")


def flight_flip_prob(envelope, qois: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """``P(label wrong) = Phi(-|m| / sigma_m)`` of each real run, with its measured (absolute) QoI
    noise: ``sigma_m = sigma_binding / s`` for the binding limit's QoI and scale."""
    from scipy.special import ndtr

    m = envelope.margins(qois)
    j = np.argmin(m, axis=1)
    rows = np.arange(len(j))
    qoi_of = np.asarray(envelope._index)[j]
    scale = np.array([lim.s for lim in envelope.limits])[j]
    sigma_m = sigma[rows, qoi_of] / scale
    return ndtr(-np.abs(m[rows, j]) / np.maximum(sigma_m, 1e-300))


def refine(model: EnvelopeModel, problem: Problem, flights: FlightSamples, settings: RefineSettings = RefineSettings(),
           sim: SimulationRuns | None = None) -> RefineResult:
    """Refit ``model`` with the real runs ``flights`` joined to its simulation runs (``sim``, rebuilt
    by `simulation_runs` when not given). Raises ``ConfigError`` for a non-quadrotor model. BLAS
    runs one thread, as in `training.trainer.fit`: the refit does not depend on the cores."""
    with one_blas_thread():
        return _refine(model, problem, flights, settings, sim)


def _refine(model, problem, flights, settings, sim) -> RefineResult:
    check_quadrotor(model)
    if len(flights) == 0:
        raise ConfigError("LOG", "the logs hold no settled offboard body-rate setpoint while armed, inside the model's box",
                          "logs with SET_ATTITUDE_TARGET body rates (type_mask 128) and the vehicle's ATTITUDE")
    sim = sim if sim is not None else simulation_runs(model, problem, settings)
    config = train_config_of(model.meta) if "train_config" in model.meta else TrainConfig(eps_ref=float(model.meta.get("eps_ref", 0.05)))
    kind = "qoi" if config.shipped_critic == "qoi_distilled" else config.shipped_critic  # a distilled critic's output is "qoi"
    if model.critic is not None and kind != model.critic.output and model.critic.output in ("qoi", "reward"):
        config = replace(config, shipped_critic=model.critic.output)
    if model.gate is not None:  # the refined model keeps the strictness its file had (a file from before 4: 2)
        config = replace(config, sign_gate_k=model.gate.k, sign_gate_sure_k=model.gate.sure_k)
    env = model.envelope
    x_real = model.box.to_unit(flights.a)
    dist = cKDTree(x_real).query(sim.x_unit)[0] if len(sim.x_unit) else np.zeros(0)
    kept = dist >= settings.supersede_radius
    X = np.vstack([sim.x_unit[kept], x_real])
    Q = np.vstack([sim.qois[kept], flights.qois])
    # a real run's noise is measured (``flights.sigma``, in its label weight); for eq. 17's weighted
    # error it counts as a run at the reference tolerance: its gyro noise (~0.005 rad/s) as a
    # relative tolerance would divide its error by ~0.005 and blind the detector's cutoff
    E = np.concatenate([sim.eps[kept], np.full(len(x_real), config.eps_ref)])
    real = np.concatenate([np.zeros(int(kept.sum()), bool), np.ones(len(x_real), bool)])
    F = env.f_hat(Q)
    valid = np.nan_to_num(F, nan=-1.0) >= 0
    p_wrong = np.concatenate([label_flip_prob(env, sim.qois[kept], sim.eps[kept]),
                              flight_flip_prob(env, flights.qois, flights.sigma)])
    svc = fit_svm(X, valid, E, config.eps_ref, config.svm, p_wrong=p_wrong)
    if svc is None:
        svc = ConstantClassifier(1 if valid.all() else -1)
    hist = History(x_unit=list(X), qois=list(Q), f_hat=list(F), eps=list(E))
    critic = _fit_critic(X, Q, reward_of(F), problem, settings.seed, config, eps=E)
    stats = _error_stats(hist, critic, real, problem, settings.seed, config)
    meta = {k: v for k, v in model.meta.items() if k not in ("path", "misclassification")}
    meta["refined"] = {"from": model.meta.get("path"), "logs": [lg["log"] for lg in flights.logs],
                       "flight_samples": int(len(x_real)), "simulation_runs": int(len(sim.x_unit)),
                       "superseded_runs": int((~kept).sum()), "simulation_source": sim.source,
                       "supersede_radius": settings.supersede_radius, "seed": settings.seed,
                       "flight_settings": {f.name: getattr(settings.flight, f.name) for f in fields(FlightDataSettings)}}
    new = EnvelopeModel(model.box, env, svm_params(svc, X, valid), critic, stats, meta)
    attach_sign_gate(new, X, Q, E, settings.seed, config)  # on the refined runs, flights included
    summary = diff_summary(model, new, flights, settings)
    summary.update({"logs": flights.logs, "flight_samples": int(len(x_real)), "simulation_runs": int(len(sim.x_unit)),
                    "superseded_runs": int((~kept).sum()), "simulation_source": sim.source,
                    "reproduced": sim.reproduced,
                    "flight_valid_share": round(float(np.mean(valid[real])), 4)})
    return RefineResult(new, summary)


def _same_svm(a, b) -> bool:
    """Whether the re-run fit's classifier ``a`` is the model's ``b``: the same kind (one SVM or an
    intersection), and every SVM of it the same intercept and number of support vectors."""
    parts_a = a.parts if isinstance(a, SVMIntersection) else (a,)
    parts_b = b.parts if isinstance(b, SVMIntersection) else (b,)
    return type(a) is type(b) and len(parts_a) == len(parts_b) and all(
        bool(np.isclose(p.intercept, q.intercept, rtol=1e-9, atol=1e-12))
        and p.support_vectors.shape == q.support_vectors.shape for p, q in zip(parts_a, parts_b))


def _error_stats(hist: History, critic, real: np.ndarray, problem: Problem, seed: int, config: TrainConfig) -> dict:
    """The detector's error statistics as the trainer computes them (held-out K-fold errors, from
    the runs at or below eps_ref when there are enough), plus the flight runs' own."""
    X, F, E, _ = hist.arrays()
    r = reward_of(F)
    rbar = _critic_rewards(critic, X)
    cv = cross_validated_rewards(hist, problem, seed, config)
    stats = critic_error_stats(r, rbar, cv, E, config)
    held = rbar if cv is None else cv
    stats["flight"] = error_stats(r[real], held[real], E[real])
    return stats


def _stats(d: dict | None) -> dict:
    d = d or {}
    return {k: (None if d.get(k) is None or not math.isfinite(float(d[k])) else round(float(d[k]), 5)) for k in STAT_KEYS}


def diff_summary(old: EnvelopeModel, new: EnvelopeModel, flights: FlightSamples, settings: RefineSettings = RefineSettings()) -> dict:
    """How ``new`` differs from ``old``: class changes over the box and the flown region, the error
    statistics, and each critic's error on the flight runs (the old one never saw them)."""
    rng = np.random.default_rng([settings.seed, 17])
    a = old.box.uniform(settings.summary_samples, rng)
    x_real = old.box.to_unit(flights.a)
    flown = np.clip(np.repeat(x_real, 20, axis=0) + settings.flown_jitter * rng.standard_normal((20 * len(x_real), old.box.dim)), -1, 1)
    a_flown = old.box.from_unit(flown)
    before, after = old.predict_valid(a), new.predict_valid(a)
    fb, fa = old.predict_valid(a_flown), new.predict_valid(a_flown)
    r = reward_of(old.envelope.f_hat(flights.qois))
    doc = {
        "box_changed_share": round(float(np.mean(before != after)), 5),
        "box_valid_share": {"before": round(float(before.mean()), 5), "after": round(float(after.mean()), 5)},
        "flown_changed_share": round(float(np.mean(fb != fa)), 5),
        "flown_valid_share": {"before": round(float(fb.mean()), 5), "after": round(float(fa.mean()), 5)},
        "error_stats": {"before": _stats(old.error_stats), "after": _stats(new.error_stats),
                        "after_flight_held_out": _stats(new.error_stats.get("flight"))},
        "flight_critic_error": {},
        "support_vectors": {"before": int(len(old.svm.support_vectors)), "after": int(len(new.svm.support_vectors))},
    }
    for name, m in (("before", old), ("after", new)):
        if m.critic is not None:
            err = np.abs(_critic_rewards(m.critic, x_real) - r)
            doc["flight_critic_error"][name] = {"mean_err": round(float(err.mean()), 5), "q95_err": round(float(np.quantile(err, 0.95)), 5),
                                                "max_err": round(float(err.max()), 5), "in_sample": name == "after"}
    return doc
