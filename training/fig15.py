"""Fig. 15: fault detection on online quadrotor inputs, the paper's protocol, beside a classical detector.

Each stream (one seed) is ``N_INPUTS`` online inputs drawn uniformly over the model's box; the QoIs
``[p, phi_dot, theta_dot]`` of each (the quadrotor's kinematics) are measured with white noise of
``sigma0`` per QoI, raised to ``3 sigma0`` from input ``INJECT_AT``. Every detector calibrates on the
first ``CALIBRATE`` inputs and runs with the daemon's debounce (`mavguard.config.DetectorConfig`):

- ``standardized``: the daemon's detector (`mavguard.health`'s statistic with the QoI noise
  ``sigma0`` as the sensors' spread): ``|r_observed - rbar(a)|`` over its expected size at ``a``;
- ``window``: the daemon's window check (`mavguard.window`) on the same streams: the QoIs' offset
  from ``q(a)`` over ``sigma0``, consecutive differences summed over ``window_inputs``; it does not
  use the critic (the critic's own error is what hides the noise from ``standardized``);
- ``daemon``: both, as the daemon runs them (the first raise of either);
- ``paper``: eq. 16-17 as printed, ``|r_observed - rbar(a)|`` against ``mean + k sigma`` of the
  calibration (``detector.statistic: paper``);
- ``chi2``: the normalized innovation squared of a filterpy Kalman filter on the QoIs' offset from
  the model's ``q(a)``, against the chi-square quantile ``1 - alpha`` (3 degrees of freedom).

Per detector: detection rate (raised at or after ``INJECT_AT`` within the stream), median and
90th-percentile delay in inputs, and the share of streams with a false alarm before ``INJECT_AT``.
``python -m training.fig15 --model MODEL [--seeds 50] [--out DIR]``; `bench_section` is what
``mavguard-train bench`` adds to its report.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

N_INPUTS, CALIBRATE, INJECT_AT = 600, 300, 400
DETECTORS = ("daemon", "standardized", "window", "paper", "chi2")
CHI2_ALPHA = 1e-3
"""The chi-square baseline's tail probability per input."""
SIGMA0 = 0.05
"""QoI measurement noise (rad/s) before the injection."""


def streams(model, seed: int, sigma0: float = SIGMA0):
    """Inputs, true QoIs and measured QoIs of one stream."""
    from mavguard.residual import qois_of_inputs

    rng = np.random.default_rng([seed, 15])
    a = rng.uniform(model.box.lo, model.box.hi, size=(N_INPUTS, len(model.box.lo)))
    q = qois_of_inputs(a)
    scale = np.where(np.arange(N_INPUTS) >= INJECT_AT, 3.0, 1.0)[:, None]
    return a, q, q + rng.normal(0.0, sigma0, q.shape) * scale


def _first_raise(events):
    """(index of the first raise before INJECT_AT or None, delay of the first raise at or after it or None)."""
    before = next((i for i, e in events if e == "raised" and i < INJECT_AT), None)
    after = next((i - INJECT_AT for i, e in events if e == "raised" and i >= INJECT_AT), None)
    return before, after


def _either(one, other):
    """The first raise of two detectors run side by side, as the daemon runs them."""
    def first(a, b):
        return b if a is None else a if b is None else min(a, b)
    return first(one[0], other[0]), first(one[1], other[1])


def run_stream(model, seed: int, critic_error, sigma0: float = SIGMA0, chi2_alpha: float | None = None):
    from filterpy.kalman import KalmanFilter

    from mavguard.config import DetectorConfig
    from mavguard.consistency import chi2_quantile
    from mavguard.detector import FaultDetector, model_cutoff
    from mavguard.residual import expected_size, reward_of_qois
    from mavguard.window import WindowCheck

    a, q_true, q_meas = streams(model, seed, sigma0)
    rbar = model.critic_reward(a)
    r_obs = reward_of_qois(model.envelope, q_meas)
    err = np.abs(r_obs - rbar)
    cfg = DetectorConfig(calibration_inputs=CALIBRATE)
    out = {}
    # the daemon's standardized statistic; when a fault is active its detector is reset as after
    # clearing, so the next raise counts from there (we only need the first raise either side)
    std = FaultDetector(cfg.z_limit, cfg, floor=cfg.z_limit)
    dq = np.full(3, sigma0)
    z = np.array([err[i] / expected_size(model.envelope, critic_error.scale(rbar[i]), q_true[i], dq)[0] for i in range(N_INPUTS)])
    out["standardized"] = _first_raise([(i, std.update(v)) for i, v in enumerate(z)])
    # the daemon's window check (mavguard.window) on the same QoI residuals, standardized by the same dq
    window = WindowCheck(cfg)
    out["window"] = _first_raise([(i, window.update((q_meas[i] - q_true[i]) / dq)[2]) for i in range(N_INPUTS)])
    out["daemon"] = _either(out["standardized"], out["window"])
    paper = FaultDetector(model_cutoff(model.error_stats, cfg.k_sigma), DetectorConfig(calibration_inputs=CALIBRATE))
    out["paper"] = _first_raise([(i, paper.update(v)) for i, v in enumerate(err)])
    kf = KalmanFilter(dim_x=3, dim_z=3)
    kf.x, kf.F, kf.H = np.zeros((3, 1)), np.eye(3), np.eye(3)
    kf.P, kf.R, kf.Q = np.eye(3) * sigma0 ** 2, np.eye(3) * sigma0 ** 2, np.eye(3) * 1e-8
    threshold = chi2_quantile(1.0 - (CHI2_ALPHA if chi2_alpha is None else chi2_alpha), 3)
    chi = FaultDetector(threshold, cfg, floor=threshold, k_sigma=cfg.sensor_k_sigma)
    events = []
    for i in range(N_INPUTS):
        kf.predict()
        kf.update((q_meas[i] - q_true[i]).reshape(3, 1))
        nis = float((kf.y.T @ kf.SI @ kf.y)[0, 0])
        events.append((i, chi.update(nis)))
    out["chi2"] = _first_raise(events)
    return out


def run(model, seeds: int = 50, sigma0: float = SIGMA0) -> dict:
    from mavguard.residual import CriticErrorModel

    critic_error = CriticErrorModel.fit(model)
    per = {name: {"before": [], "delay": []} for name in DETECTORS}
    for seed in range(seeds):
        for name, (before, delay) in run_stream(model, seed, critic_error, sigma0).items():
            per[name]["before"].append(before)
            per[name]["delay"].append(delay)
    rows = []
    for name, d in per.items():
        delays = [v for v in d["delay"] if v is not None]
        rows.append({"detector": name, "streams": seeds, "detection_rate": len(delays) / seeds,
                     "median_delay_inputs": float(np.median(delays)) if delays else None,
                     "p90_delay_inputs": float(np.percentile(delays, 90)) if delays else None,
                     "false_alarm_streams": sum(v is not None for v in d["before"]) / seeds})
    from mavguard.config import DetectorConfig

    cfg = DetectorConfig()
    return {"protocol": {"inputs": N_INPUTS, "calibrate": CALIBRATE, "inject_at": INJECT_AT, "sigma0": sigma0,
                         "injected": "QoI noise 3 sigma0", "seeds": seeds,
                         "settings": {"debounce": cfg.debounce, "z_limit": cfg.z_limit, "window_inputs": cfg.window_inputs,
                                      "window_of": cfg.window_of, "window_alpha": cfg.window_alpha, "chi2_alpha": CHI2_ALPHA}},
            "rows": rows}


def markdown(doc: dict) -> str:
    p = doc["protocol"]
    lines = [f"Fig. 15: {p['seeds']} streams of {p['inputs']} online quadrotor inputs, calibrated on the first {p['calibrate']}, "
             f"QoI noise {p['sigma0']:g} rad/s raised to 3 sigma0 at input {p['inject_at']}", "",
             "| detector | detected | median delay (inputs) | 90th pct delay | streams with a false alarm before |",
             "|---|---|---|---|---|"]
    for r in doc["rows"]:
        med = "-" if r["median_delay_inputs"] is None else f"{r['median_delay_inputs']:.0f}"
        p90 = "-" if r["p90_delay_inputs"] is None else f"{r['p90_delay_inputs']:.0f}"
        lines.append(f"| {r['detector']} | {r['detection_rate']:.0%} | {med} | {p90} | {r['false_alarm_streams']:.0%} |")
    st = p.get("settings")
    if st:
        lines += ["", f"All with the daemon's debounce ({st['debounce']} exceedances in a row). daemon = standardized (per input, "
                  f"z_limit {st['z_limit']:g}) or window ({st['window_inputs']} inputs, {st['window_of']}, tail "
                  f"{st['window_alpha']:g} per window); chi2: tail {st['chi2_alpha']:g} per input. The window does not use the "
                  "critic: eq. 16's per-input residual is dominated by the critic's own error, under which a 3 sigma0 noise hides."]
    return "\n".join(lines) + "\n"


def bench_section(model_path, seeds: int = 50) -> tuple[list[dict], str]:
    """Rows for ``bench --json``'s ``fault_detection`` key and the Markdown for ``summary.md``."""
    from mavguard.model import load_model

    doc = run(load_model(model_path), seeds)
    return doc["rows"], markdown(doc)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--sigma0", type=float, default=SIGMA0)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from mavguard.model import load_model

    doc = run(load_model(args.model), args.seeds, args.sigma0)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "fig15.json").write_text(json.dumps(doc, indent=1))
        (args.out / "fig15.md").write_text(markdown(doc))
    print(json.dumps(doc) if args.json else markdown(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
