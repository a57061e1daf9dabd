"""Hard flying without a fault, lockstep: does the Monitor stay silent? (issue 12's must-show)

``python -m training.quiet_flight --model MODEL [--minutes 10] [--mode offboard|acro|both] [--seed 3]
[--fallback-every-s 10] [--json] [--out FILE]``

A closed-loop flight of sitl_mock through the daemon's Monitor on the simulator's clock
(`training.flights.fly`), with no fault in the scenario:

- ``offboard``: the aggressive companion `training.flights.hard_requests` over the whole trained
  box: uniform requests up to and beyond its rates (replaced ones: at the box's edge the filter's
  look-ahead replaces what would leave it, so these alone give no fallback), steps, sine sweeps,
  climbs to the box's angle edge and holds there; and every ``--fallback-every-s`` (from 5 s on)
  0.2 s of requests that are not numbers, as from a companion with a bug: each gets the fallback
  (the vehicle levels itself), and the requests after it are flown again;
- ``acro``: the scripted pilot's ACRO sticks (`training.flights.acro_pilot`: stick steps, full roll
  flips, full pitch loops through ±90°, a sweep), no offboard stream.

Printed (a human summary, or one JSON object with ``--json``; ``--out`` writes the JSON too): the
minutes flown on the vehicle's clock, the requests and what became of them (forwarded, replaced,
fallback, dropped = refused), the alarms by severity and by check (the alarm's text without its
numbers), and per detector statistic its peak against its cutoff: the input whose statistic came
closest to (or furthest over) the cutoff in force then, counted only where the detector could
alarm (after its calibration, or during it for one that alarms while calibrating), and how many
inputs it judged. The claim checked is 0 CRITICAL alarms; `tests/test_detection_flights.py` checks
it for 90 s, this command for as long as asked.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path

from mavguard.statustext import SEVERITY_NAMES

FALLBACK_BURST_S = 0.2


class WithFallbacks:
    """``requests`` with a burst of NaN requests (``FALLBACK_BURST_S`` long) every ``every_s`` from 5 s on."""

    def __init__(self, requests, every_s: float):
        self.requests, self.every_s = requests, every_s

    def __call__(self, t_s, angles_rad):
        rates = self.requests(t_s, angles_rad)
        if rates is not None and self.every_s > 0 and t_s >= 5.0 and (t_s - 5.0) % self.every_s < FALLBACK_BURST_S:
            return (math.nan, math.nan, math.nan)
        return rates


class Peak:
    """Wraps one `mavguard.detector.FaultDetector`'s ``update`` on one instance: records the
    statistic that came closest to the cutoff in force (the cutoff before the update, as eq. 16
    compares), where the detector could alarm."""

    def __init__(self, name: str, detector):
        self.name, self.detector = name, detector
        self.judged = 0
        self.peak = self.cutoff_at_peak = self.ratio = -math.inf
        self.t_s = math.nan
        self.now_s = math.nan
        update = detector.update

        def recording(stat):
            stat = float(stat)
            if math.isfinite(stat) and (not detector.calibrating or detector.alarm_while_calibrating):
                self.judged += 1
                cutoff = detector.cutoff
                ratio = stat / cutoff if cutoff > 0 else math.inf
                if ratio > self.ratio:
                    self.ratio, self.peak, self.cutoff_at_peak, self.t_s = ratio, stat, cutoff, self.now_s
            return update(stat)

        detector.update = recording

    def record(self) -> dict:
        seen = self.judged > 0
        return {"check": self.name, "judged": self.judged, "peak": round(self.peak, 4) if seen else None,
                "cutoff": round(self.cutoff_at_peak, 4) if seen else None,
                "peak_over_cutoff": round(self.ratio, 4) if seen else None,
                "t_s": round(self.t_s, 3) if seen else None,
                "final_cutoff": round(self.detector.cutoff, 4), "calibrating": self.detector.calibrating}


def hook(monitor) -> list[Peak]:
    """A `Peak` on every detector statistic the Monitor's `mavguard.health.Health` runs."""
    h = monitor.health
    found = [("critic z (eq. 16)" if h.standardized else "critic err (eq. 16)", h.detector),
             ("critic window", h.window.detector if h.window is not None else None),
             ("gyro/attitude NIS", h.gyro_check.detector if h.gyro_check is not None else None),
             ("gyro/attitude gap", h.sensor_check),
             ("tracking", h.tracking.detector if h.tracking is not None else None),
             ("rate-loop gain", h.tracking.gain.detector if h.tracking is not None and h.tracking.gain is not None else None)]
    return [Peak(name, det) for name, det in found if det is not None]


def quiet_flight(model, minutes: float, mode: str, seed: int = 3, settings=None, fallback_every_s: float = 10.0) -> dict:
    """One flight of ``minutes`` (module docstring) and what it gave."""
    from .flights import acro_scenario, fly, hard_requests, offboard_scenario

    duration_s = 60.0 * minutes
    peaks: list[Peak] = []

    def watch(monitor):
        peaks.extend(hook(monitor))
        finish = monitor.health.finish

        def timed(pending, armed):  # the time of the input each Peak sees
            for p in peaks:
                p.now_s = pending.state.t_s
            return finish(pending, armed)
        monitor.health.finish = timed

    if mode == "offboard":
        flight = fly(offboard_scenario(duration_s, seed=seed), model, settings, requests=WithFallbacks(hard_requests(duration_s, seed=seed), fallback_every_s),
                     watch=watch)
    elif mode == "acro":
        flight = fly(acro_scenario(duration_s, seed=seed), model, settings, watch=watch)
    else:
        raise ValueError(f"mode must be offboard or acro, got {mode!r}")
    from .detection_bench import _family

    alarms = flight.alarms
    by_severity = Counter(SEVERITY_NAMES[a.severity] for a in alarms)
    by_check = Counter(f"{SEVERITY_NAMES[a.severity]} {a.kind}: {_family(a.text)}" for a in alarms)
    decisions = dict(flight.decisions)
    critical = flight.critical()
    return {"mode": mode, "seed": seed, "minutes_flown": round(flight.t_s / 60.0, 4),
            "requests": sum(decisions.values()),
            "forwarded": decisions.get("forward", 0), "replaced": decisions.get("replace", 0),
            "fallback": decisions.get("fallback", 0), "refused": decisions.get("drop", 0),
            "alarms": len(alarms), "alarms_sent": sum(a.send for a in alarms), "alarms_by_severity": dict(sorted(by_severity.items())),
            "alarms_by_check": dict(sorted(by_check.items())),
            "critical": len(critical), "first_critical": [f"{a.t_s:.3f} {a.text}" for a in critical[:5]],
            "statistics": [p.record() for p in peaks]}


def summary(doc: dict) -> str:
    lines = [f"{doc['mode']} (seed {doc['seed']}): {doc['minutes_flown']:.2f} min flown (vehicle clock), "
             f"{doc['requests']} requests: {doc['forwarded']} forwarded, {doc['replaced']} replaced, "
             f"{doc['fallback']} fallback, {doc['refused']} refused",
             f"  alarms: {doc['alarms']} logged, {doc['alarms_sent']} sent ({', '.join(f'{k} {v}' for k, v in doc['alarms_by_severity'].items()) or 'none'}); "
             f"CRITICAL: {doc['critical']}"]
    lines += [f"    {n:5d}  {k}" for k, n in doc["alarms_by_check"].items()]
    lines += [f"    {t}" for t in doc["first_critical"]]
    lines.append("  statistic peaks (where the detector could alarm):")
    for s in doc["statistics"]:
        if s["judged"]:
            lines.append(f"    {s['check']:<20} peak {s['peak']:10.3f} against cutoff {s['cutoff']:9.3f} "
                         f"({s['peak_over_cutoff']:.2f} of it, t {s['t_s']:.2f} s) over {s['judged']} inputs")
        else:
            lines.append(f"    {s['check']:<20} judged nothing (calibrating: {s['calibrating']})")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--mode", choices=("offboard", "acro", "both"), default="both")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--fallback-every-s", type=float, default=10.0, help="offboard: a 0.2 s burst of NaN requests this often (0 = none)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    from mavguard.model import load_model

    model = load_model(args.model)
    modes = ("offboard", "acro") if args.mode == "both" else (args.mode,)
    docs = [dict(quiet_flight(model, args.minutes, mode, args.seed, fallback_every_s=args.fallback_every_s), model=str(args.model)) for mode in modes]
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(docs, indent=1))
    print(json.dumps(docs) if args.json else "\n".join(summary(d) for d in docs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
