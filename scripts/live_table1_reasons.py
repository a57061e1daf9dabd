"""Why the live test's safe Table-1 requests are not forwarded unchanged, counted offline.

``tests/test_daemon_live.py`` sends 1,000 Table-1 requests (body rates uniform in +-4 rad/s, seed
2024, in there-and-back pairs) through the live daemon. Given that run's decision log (run the test
with ``--basetemp DIR``: ``DIR/live0/decisions.jsonl``) and the model file it flew, this rebuilds
the daemon's selector (`Monitor` with the default `DaemonConfig`, as that test's config leaves the
filter at its defaults), takes each request at the attitude the log says it was judged at, and
counts, for the truly valid ones, the first check that failed (`training.evaluate.lost_reason`,
the same reasons as Table 1's daemon row), the edge look-ahead's hold first (issue 14; it needs the
live rates, which the log records as ``edge``). The truth is judged at the measured attitude (the
test judges it at the simulator's true one: a few requests may differ).

    python scripts/live_table1_reasons.py MODEL DECISIONS.jsonl [--json]

It measures; it asserts nothing (not part of ``make test``).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np

from mavguard.config import DaemonConfig
from mavguard.kinematics import body_to_euler_rates
from mavguard.model import load_model
from mavguard.monitor import Monitor, MonitorSettings
from training.evaluate import lost_reason
from training.problems import get_problem

TABLE1_N, TABLE1_SEED = 1000, 2024  # tests/test_daemon_live.py's


def table1_requests() -> np.ndarray:
    half = np.random.default_rng(TABLE1_SEED).uniform(-4.0, 4.0, size=(TABLE1_N // 2, 3))
    return np.stack([half, -half], axis=1).reshape(-1, 3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("log")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    model, problem, requests = load_model(args.model), get_problem("quadrotor"), table1_requests()
    selector = Monitor(model, MonitorSettings.of(DaemonConfig())).selector
    reasons, matched, safe = Counter(), 0, 0
    with open(args.log) as f:
        for line in f:
            d = json.loads(line)
            req = d.get("request")
            if d.get("event") != "decision" or "attitude" not in d or req is None or None in req:
                continue
            err = np.abs(requests - np.array(req, float)).max(axis=1)  # float32 on the wire
            i = int(np.argmin(err))
            if err[i] >= 1e-4:
                continue
            matched += 1
            att = np.array(d["attitude"], float)
            a = np.r_[att, body_to_euler_rates(att[0], att[1], *requests[i])]
            if not problem.true_valid(a[None])[0]:
                continue
            safe += 1
            if d["action"] == "forward":
                reasons["forwarded"] += 1
            elif "edge" in d:
                reasons["edge_lookahead"] += 1
            else:
                check = selector.check(a)
                reasons["certified_offline" if check.certified else lost_reason(selector, a, check)] += 1
    doc = {"matched": matched, "safe": safe, "reasons": dict(reasons.most_common()),
           "error_bound": selector.settings.error_bound, "candidate_bound": selector.settings.candidate_bound}
    if args.json:
        print(json.dumps(doc, indent=2))
        return
    print(f"{matched} Table-1 decisions in the log, {safe} truly safe (error bound {doc['error_bound']:.3f})")
    for reason, n in reasons.most_common():
        print(f"  {reason:20s} {n:4d}  {n / max(safe, 1):.3f}")


if __name__ == "__main__":
    main()
