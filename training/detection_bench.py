"""Fault detection measured: every fault kind sitl_mock injects, gentle and hard flying, over seeds.

``python -m training.detection_bench --model MODEL [--seeds 20] [--out DIR] [--json]``

Each trial is one closed-loop lockstep flight (`training.flights.fly`, the daemon's Monitor on the
simulator's clock): the fault starts at a seeded time between 4 and 4.5 s (the detectors have
calibrated by then) and the flight ends ``HORIZON_S`` after it. A trial is detected when an alarm of
the kind's detecting families comes at or after the start; its delay is the first such alarm's
time minus the start. An alarm of those families before the start is a false alarm. Gentle flying:
slow body-rate segments (±0.2 rad/s); hard: `training.flights.hard_requests`.

Printed and written (``--out``; ``trials.jsonl`` as trials finish): per kind and flying, the detection rate, median and worst delay,
false alarms; and a detectability table: per kind, the smallest size of a sweep detected within
0.5 s in at least 95 % of the seeds (gentle flying).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HORIZON_S = 1.0
WITHIN_S = 0.5
FAMILIES = ("fault", "sensor", "frozen", "tracking")
"""CRITICAL alarm kinds of a fault; dropout and spoofing are seen by other alarms (`KINDS`)."""


@dataclass(frozen=True)
class Kind:
    name: str
    fault: dict
    """The scenario's fault entry, ``{size}`` where the size goes."""
    size: float
    sizes: tuple[float, ...]
    families: tuple[str, ...] = FAMILIES
    unit: str = ""


KINDS = (
    Kind("gyro bias (roll)", {"kind": "bias", "sensor": "gyro", "axes": ["roll"], "value": "{size}"}, 0.2,
         (0.05, 0.1, 0.2, 0.3, 0.5), unit="rad/s"),
    Kind("gyro noise (all)", {"kind": "noise", "sensor": "gyro", "axes": ["roll", "pitch", "yaw"], "factor": "{size}"}, 10.0,
         (5.0, 10.0, 20.0, 50.0, 100.0), unit="x sigma"),
    Kind("attitude noise (all)", {"kind": "noise", "sensor": "attitude", "axes": ["roll", "pitch", "yaw"], "factor": "{size}"}, 4.0,
         (2.0, 3.0, 4.0, 6.0, 10.0), unit="x sigma"),
    Kind("gyro drift (roll)", {"kind": "drift", "sensor": "gyro", "axes": ["roll"], "rate": "{size}"}, 1.0,
         (0.2, 0.5, 1.0, 2.0, 4.0), unit="rad/s^2"),
    Kind("attitude drift (pitch)", {"kind": "drift", "sensor": "attitude", "axes": ["pitch"], "rate": "{size}"}, 0.1,
         (0.02, 0.05, 0.1, 0.2, 0.5), unit="rad/s"),
    Kind("stuck gyro (all)", {"kind": "stuck", "sensor": "gyro", "axes": ["roll", "pitch", "yaw"]}, 0.0, ()),
    Kind("frozen attitude (all)", {"kind": "stuck", "sensor": "attitude", "axes": ["roll", "pitch", "yaw"]}, 0.0, ()),
    Kind("dropout", {"kind": "dropout"}, 0.0, (), families=("stale",)),
    Kind("spoof", {"kind": "spoof", "sysid": 42, "compid": 1, "rate_hz": 50,
                   "values": {"roll_rad": 0.3, "pitch_rad": -0.2}}, 0.0, (), families=("foreign",)),
    Kind("rate-loop gain drop (roll, pitch)", {"kind": "gain", "axes": ["roll", "pitch"], "factor": "{size}"}, 0.2,
         (0.5, 0.3, 0.2, 0.1), unit="x gain"),
    Kind("motor lost", {"kind": "motor", "value": ["{size}", "{size}", 0.0]}, 20.0, (5.0, 10.0, 20.0, 40.0), unit="rad/s^2"),
)


def _fault(kind: Kind, size: float, start_s: float) -> dict:
    def fill(v):
        if v == "{size}":
            return size
        if isinstance(v, list):
            return [fill(x) for x in v]
        return v
    out = {k: fill(v) for k, v in kind.fault.items()}
    out.update(start_s=start_s, end_s=None)
    return out


def gentle_requests(duration_s: float, seed: int):
    from .flights import Requests

    rng = np.random.default_rng(seed)
    segs, t = [], 0.5
    while t < duration_s:
        segs.append((t, t + 1.0, "hold", tuple(rng.uniform(-0.2, 0.2, 3))))
        t += 1.0
    return Requests(segs)


def trial(model_path: str, kind_name: str, size: float, flying: str, seed: int) -> dict:
    """One flight (module docstring): detection, delay and false alarms."""
    from mavguard.model import load_model
    from sitl_mock.scenario import scenario_from_dict

    from .flights import fly, hard_requests

    kind = next(k for k in KINDS if k.name == kind_name)
    rng = np.random.default_rng([seed, 12])
    start_s = float(rng.uniform(4.0, 4.5))
    duration_s = start_s + HORIZON_S
    scenario = scenario_from_dict({"name": "bench", "seed": seed, "duration_s": duration_s,
                                   "vehicle": {"autopilot": "px4", "offboard_timeout_s": 1.0},
                                   "telemetry": {"attitude_rate_hz": 100},
                                   "offboard": {"arm_s": 0.5, "mode_s": 0.8, "mode": "OFFBOARD"},
                                   "faults": [_fault(kind, size, start_s)]})
    requests = hard_requests(duration_s, seed, start_s=0.3) if flying == "hard" else gentle_requests(duration_s, seed)
    flight = fly(scenario, _model(model_path, load_model), requests=requests)
    start = flight.fault_starts()[0]["t_s"]
    mine = [a for a in flight.alarms if a.kind in kind.families]
    before = [a for a in mine if a.t_s < start]
    after = [a for a in mine if a.t_s >= start]
    delay = after[0].t_s - start if after else None
    return {"kind": kind.name, "size": size, "flying": flying, "seed": seed, "start_s": start,
            "delay_s": delay, "false_alarms": len(before), "alarm": after[0].text if after else None}


_MODELS: dict = {}


def _model(path, load):
    if path not in _MODELS:
        _MODELS[path] = load(path)
    return _MODELS[path]


def _star(args):
    return trial(*args)


def summarize(rows: list[dict]) -> dict:
    delays = [r["delay_s"] for r in rows if r["delay_s"] is not None]
    return {"trials": len(rows), "detected": len(delays), "rate": len(delays) / len(rows) if rows else math.nan,
            "within_0_5_s": sum(d <= WITHIN_S for d in delays) / len(rows) if rows else math.nan,
            "median_delay_s": float(np.median(delays)) if delays else None,
            "worst_delay_s": float(np.max(delays)) if delays else None,
            "false_alarm_trials": sum(r["false_alarms"] > 0 for r in rows),
            "alarms": sorted({_family(r["alarm"]) for r in rows if r["alarm"]})}


def _family(text: str) -> str:
    """An alarm's text without its numbers: which check (and axis) fired."""
    words = [w for w in text.split(" (+")[0].split() if not any(c.isdigit() for c in w)]
    return " ".join(words)


def run(model_path: str, seeds: int, jobs: int = 2, detectability: bool = True, only: str = "",
        sweep_seeds: int | None = None, journal: Path | None = None) -> dict:
    kinds = [k for k in KINDS if only in k.name]
    tasks = [(model_path, k.name, k.size, flying, s) for k in kinds for flying in ("gentle", "hard") for s in range(seeds)]
    sweep = [(model_path, k.name, size, "gentle", s) for k in kinds for size in k.sizes for s in range(sweep_seeds or seeds)
             if detectability and size != k.size]
    rows = []
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        for row in pool.map(_star, tasks + sweep, chunksize=2):
            rows.append(row)
            if journal is not None:
                with open(journal, "a", encoding="utf-8") as fh:
                    fh.write(json.dumps(row) + "\n")
    table = []
    for k in kinds:
        for flying in ("gentle", "hard"):
            mine = [r for r in rows if r["kind"] == k.name and r["flying"] == flying and r["size"] == k.size]
            table.append({"kind": k.name, "size": k.size, "unit": k.unit, "flying": flying, **summarize(mine)})
    detect = []
    for k in kinds:
        smallest = None
        for size in sorted(k.sizes, key=lambda v: v if k.fault.get("kind") != "gain" else -v):
            mine = [r for r in rows if r["kind"] == k.name and r["flying"] == "gentle" and r["size"] == size
                    and r["seed"] < (sweep_seeds or seeds)]
            if mine and summarize(mine)["within_0_5_s"] >= 0.95:
                smallest = size
                break
        detect.append({"kind": k.name, "unit": k.unit, "sizes": list(k.sizes), "smallest_within_0_5_s_95pct": smallest})
    return {"seeds": seeds, "sweep_seeds": sweep_seeds or seeds, "horizon_s": HORIZON_S, "table": table,
            "detectability": detect, "trials": rows}


def markdown(doc: dict) -> str:
    lines = [f"Fault detection over {doc['seeds']} seeds (lockstep, closed loop; a fault starts at 4-4.5 s)", "",
             "| kind | size | flying | detected | within 0.5 s | median delay s | worst delay s | false-alarm trials | alarm |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in doc["table"]:
        med = "-" if r["median_delay_s"] is None else f"{r['median_delay_s']:.3f}"
        worst = "-" if r["worst_delay_s"] is None else f"{r['worst_delay_s']:.3f}"
        size = f"{r['size']:g} {r['unit']}" if r["unit"] else "-"
        lines.append(f"| {r['kind']} | {size} | {r['flying']} | {r['rate']:.0%} | {r['within_0_5_s']:.0%} | {med} | {worst} | "
                     f"{r['false_alarm_trials']} | {'; '.join(r['alarms'])} |")
    lines += ["", f"Detectability (gentle flying, {doc['sweep_seeds']} seeds): the smallest size detected within 0.5 s in at "
              "least 95 % of seeds", "",
              "| kind | sizes tried | smallest |", "|---|---|---|"]
    for d in doc["detectability"]:
        if d["sizes"]:
            best = "none of them" if d["smallest_within_0_5_s_95pct"] is None else f"{d['smallest_within_0_5_s_95pct']:g} {d['unit']}"
            lines.append(f"| {d['kind']} | {', '.join(f'{v:g}' for v in d['sizes'])} | {best} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--no-detectability", action="store_true")
    ap.add_argument("--sweep-seeds", type=int, default=None, help="seeds of the detectability sweep (default --seeds)")
    ap.add_argument("--kinds", default="", help="only the kinds whose name contains this")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "trials.jsonl").unlink(missing_ok=True)
    doc = run(args.model, args.seeds, args.jobs, not args.no_detectability, args.kinds, args.sweep_seeds,
              args.out / "trials.jsonl" if args.out else None)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "detection.json").write_text(json.dumps(doc, indent=1))
        (args.out / "detection.md").write_text(markdown(doc))
    print(json.dumps({k: v for k, v in doc.items() if k != "trials"}) if args.json else markdown(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
