"""Seeded decision streams whose outcome must not change when the code is restructured.

``python tests/golden_decisions.py --write`` records them into ``tests/data/golden/`` (do that only
for a change that is meant to change decisions, and say so in the commit); the test
``test_same_decisions.py`` replays them and compares record by record.

- ``selector``: 15,000 seeded requests (state and Euler rates drawn over the trained box and a
  little beyond), each checked and, when not certified, selected in ``minimax`` mode; 1,000 more
  in ``paper`` mode. The Selector is set up as the Monitor sets it up.
- ``lockstep``: a seeded lockstep sitl_mock flight (offboard setpoints, a roll-gyro bias) replayed
  through the Monitor; its decision log (every Decision and Alarm record) in order.

Both run against the model file committed beside them, so a change of scikit-learn or torch that
would refit the test fixture differently cannot move the reference.
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).parent / "data" / "golden"
MODEL = GOLDEN / "quadrotor-fixture.mgm"
SCENARIO = GOLDEN / "lockstep_flight.yaml"
N_MINIMAX, N_PAPER = 15_000, 1_000


def _r(x, digits=9):
    if x is None:
        return None
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_r(v, digits) for v in np.asarray(x, float).tolist()]
    x = float(x)
    return round(x, digits) if math.isfinite(x) else str(x)


def _monitor(model, **filter_overrides):
    """A Monitor with the daemon's default settings, the filter's changed by ``filter_overrides``;
    the detector and the attitude filter as the reference was recorded with: eq. 16-17 as printed,
    the gap sensor check, no frozen-sensor or tracking check, a setpoint stream taken as flown in any mode, only yaw unwrapped (the reference flight rolls
    through ±pi, which that filter took for a jump) and no band near ±90° of pitch not judged."""
    from dataclasses import replace

    from mavguard.config import DetectorConfig, EstimatorConfig, FilterConfig
    from mavguard.monitor import Monitor, MonitorSettings

    detector = DetectorConfig(statistic="paper", sensor_statistic="gap", frozen_samples=0, tracking_check=False,
                              offboard_modes=[])
    return Monitor(model, MonitorSettings(filter=replace(FilterConfig(), **filter_overrides), detector=detector,
                                          estimator=EstimatorConfig(unwrap=False, singular_pitch_rad=1.57)))


def selector_records(model) -> list[dict]:
    """Check, then select, every seeded request (module docstring)."""
    rng = np.random.default_rng(20261215)
    out = []
    for mode, n in (("minimax", N_MINIMAX), ("paper", N_PAPER)):
        monitor = _monitor(model, mode=mode)
        sel, pick_rng = monitor.selector, np.random.default_rng(7)
        lo, hi = model.box.lo.copy(), model.box.hi.copy()
        lo[3:], hi[3:] = -4.5, 4.5  # a little beyond the trained rates: out-of-box requests too
        for i in range(n):
            state = rng.uniform(lo[:3] * 1.05, hi[:3] * 1.05) if i % 10 == 0 else rng.uniform(lo[:3], hi[:3])
            rates = rng.uniform(lo[3:], hi[3:]) * (0.3 if i % 3 == 0 else 1.0)
            a = np.concatenate([state, rates])
            if i % 4 == 0:  # a new measured state, as an ATTITUDE would bring
                sel.prepare(state)
            c = sel.check(a)
            rec = {"i": i, "mode": mode, "in_box": bool(c.in_box), "decision": _r(c.decision), "rbar": _r(c.rbar),
                   "path_min": _r(c.path_min), "certified": bool(c.certified)}
            if not c.certified:
                s = sel.select(a, pick_rng)
                rec.update(kind=s.kind, a=None if s.a is None else _r(s.a), distance=_r(s.distance),
                           worst_case=_r(s.worst_case), sel_rbar=_r(s.rbar), evaluated=int(s.evaluated))
            out.append(rec)
    return out


def lockstep_records(model, workdir: Path) -> list[dict]:
    """The Monitor's decision log over a seeded lockstep flight (module docstring)."""
    from pymavlink import mavutil

    from mavguard.monitor import Alarm, Decision

    truth, tlog = workdir / "truth.jsonl", workdir / "run.tlog"
    subprocess.run([sys.executable, "-m", "sitl_mock", "--lockstep", "--scenario", str(SCENARIO), "--seed", "3",
                    "--truth", str(truth), "--record", str(tlog)], check=True, capture_output=True, timeout=300)
    setpoints = [r for r in map(json.loads, truth.read_text().splitlines()) if r["kind"] == "setpoint"]
    monitor = _monitor(model)
    records, i = [], 0
    conn = mavutil.mavlink_connection(str(tlog))

    def keep(events):
        records.extend(e.record() for e in events if isinstance(e, (Decision, Alarm)))

    while (msg := conn.recv_match()) is not None:
        t_s = msg._timestamp  # lockstep: simulated seconds since the start
        while i < len(setpoints) and setpoints[i]["t_s"] <= t_s:
            r = setpoints[i]
            i += 1
            keep(monitor.on_message({"mavpackettype": "SET_ATTITUDE_TARGET", "src_system": r["sysid"],
                                     "src_component": r["compid"], **r["fields"]}, r["t_s"], "offboard"))
        keep(monitor.on_message(msg, t_s, "vehicle"))
    conn.close()
    keep(monitor.flush())
    return json.loads(json.dumps(records))  # tuples and numpy scalars as the file holds them


def write(path: Path, records: list[dict]) -> None:
    with gzip.open(path, "wt") as fh:
        for r in records:
            fh.write(json.dumps(r, sort_keys=True) + "\n")


def read(path: Path) -> list[dict]:
    with gzip.open(path, "rt") as fh:
        return [json.loads(line) for line in fh]


def main() -> None:
    import tempfile

    from mavguard.model import load_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="record the reference streams into tests/data/golden/")
    args = ap.parse_args()
    model = load_model(MODEL)
    sel = selector_records(model)
    with tempfile.TemporaryDirectory() as d:
        flight = lockstep_records(model, Path(d))
    print(f"selector: {len(sel)} records, lockstep: {len(flight)} records")
    if args.write:
        write(GOLDEN / "selector.jsonl.gz", sel)
        write(GOLDEN / "lockstep.jsonl.gz", flight)


if __name__ == "__main__":
    main()
