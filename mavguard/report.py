"""What a replay found, for a person and for a script.

``document(replay)`` is the JSON document (``replay --json`` and ``report.json``: the keys of
DESIGN.md's "JSON documents" and more); ``write_report(replay, folder)`` writes ``report.json``,
``timeline.csv``, ``decisions.jsonl`` (every decision and alarm, as the daemon's decision log) and
``timeline.png``; ``summary(doc)`` is the text for stdout; ``write_index`` lists several reports.
matplotlib is imported only to draw the plot.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .monitor import Alarm, Decision

TIMELINE_COLUMNS = ("t_s", "boot_s", "roll", "pitch", "yaw", "p", "q", "r", "phi_dot", "theta_dot", "psi_dot",
                    "margin", "armed", "monitor_margin", "monitor_fault_err", "monitor_fault_cutoff",
                    "monitor_svm_decision")
#: at most this many alarms are listed one per line in the summary
SUMMARY_ALARMS = 15


def _r(v, digits=4):
    if v is None:
        return None
    v = float(v)
    return round(v, digits) if math.isfinite(v) else None


def document(replay) -> dict:
    """The replay as one JSON-able dict; times in seconds since the log's first timestamped message."""
    st = replay.stats
    alarms = [{"t_s": _r(a.t_s), "kind": a.kind, "severity": a.severity, "text": a.text, "sent": a.send,
               "boot_s": _r(None if st.first_boot_s is None else st.first_boot_s + a.t_s),
               "unix_s": _r(st.unix_s(a.t_s), 3)} for a in replay.alarms]
    decisions = Counter(d.action for d in replay.decisions)
    return {
        "log": os.path.basename(replay.path), "path": replay.path, "format": st.format,
        "duration_s": _r(st.duration_s), "messages": st.messages, "bad_messages": st.bad_messages,
        "armed": [[_r(a), _r(b)] for a, b in replay.armed],
        "intervals": replay.intervals,
        "alarms": alarms,
        "clock": {"t0_boot_s": _r(st.first_boot_s), "t0_unix_s": _r(st.unix_s(0.0), 3) if st.unix_time else None,
                  "t0_utc": _utc(st.unix_s(0.0)) if st.unix_time else None,
                  "backwards_timestamps": st.backwards},
        "attitude_rate_hz": _r(replay.attitude_rate_hz, 3), "rate_too_low_spans": [[_r(a), _r(b)] for a, b in replay.slow_spans],
        "decisions": dict(decisions), "counters": replay.counters, "limits": replay.limits,
        "unreadable": st.unreadable, "notes": replay.notes, "read": st.record(),
    }


def _utc(unix_s):
    if unix_s is None:
        return None
    return datetime.fromtimestamp(unix_s, timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"


def write_report(replay, folder, plot: bool = True) -> dict:
    """Write the report files into ``folder`` (created); returns the document."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    doc = document(replay)
    if plot:
        try:
            import matplotlib  # noqa: F401  (the lean install may have none; everything else is written)
        except ImportError:
            plot = False
            doc["notes"] = [*doc["notes"], "timeline.png not drawn: matplotlib is not installed (pip install matplotlib)"]
    (folder / "report.json").write_text(json.dumps(doc, indent=1) + "\n")
    tl = replay.timeline
    with open(folder / "timeline.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TIMELINE_COLUMNS)
        if tl:
            cols = [np.asarray(tl[c], float) for c in TIMELINE_COLUMNS]
            for row in np.column_stack(cols):
                w.writerow(["" if not math.isfinite(v) else f"{v:.6g}" for v in row])
    with open(folder / "decisions.jsonl", "w") as fh:
        for e in replay.events:
            if isinstance(e, (Decision, Alarm)):
                fh.write(json.dumps(e.record()) + "\n")
    if plot:
        plot_timeline(replay, folder / "timeline.png")
    return doc


def plot_timeline(replay, path) -> None:
    """Body rates against their limits, the margin, the detector's statistic against its cutoff;
    alarms marked, disarmed spans shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tl, lim = replay.timeline, replay.limits
    fig, axes = plt.subplots(3, 1, figsize=(12, 8), sharex=True)
    if tl and tl["t_s"].size:
        t = tl["t_s"]
        ax = axes[0]
        for name, colour in (("p", "C0"), ("phi_dot", "C1"), ("theta_dot", "C2")):
            ax.plot(t, tl[name], colour, lw=0.7, label=name)
            for kind in ("max", "min"):
                if f"{name}_{kind}" in lim:
                    ax.axhline(lim[f"{name}_{kind}"], color=colour, ls="--", lw=0.8)
        bound = 3.0 * max([abs(v) for v in lim.values()] or [1.0])
        ax.set_ylim(-bound, bound)
        ax.set_ylabel("rad/s")
        ax.legend(loc="upper left", fontsize=8)
        axes[1].plot(t, tl["margin"], "k", lw=0.7, label="envelope margin (gyro, kinematics)")
        axes[1].plot(t, tl["monitor_margin"], "C3", lw=0.7, label="monitor margin (Kalman rates)")
        axes[1].axhline(0.0, color="r", lw=0.8)
        axes[1].set_ylim(-1.5, 1.1)
        axes[1].set_ylabel("margin")
        axes[1].legend(loc="lower left", fontsize=8)
        axes[2].plot(t, tl["monitor_fault_err"], "C4", lw=0.7, label="detector |r - rbar|")
        axes[2].plot(t, tl["monitor_fault_cutoff"], "k--", lw=0.8, label="cutoff")
        axes[2].set_ylabel("reward error")
        axes[2].legend(loc="upper left", fontsize=8)
        end = float(t[-1])
        spans, start = [], 0.0
        for a, b in replay.armed:
            spans.append((start, a))
            start = b
        spans.append((start, end))
        for ax in axes:
            for a, b in spans:
                if b > a:
                    ax.axvspan(a, b, color="0.85", zorder=0)
            for alarm in replay.alarms:
                if alarm.send:
                    ax.axvline(alarm.t_s, color="r" if alarm.severity <= 2 else "orange", lw=0.6, alpha=0.7)
    axes[0].set_title(f"{os.path.basename(replay.path)}: grey = disarmed, red/orange lines = alarms sent")
    axes[2].set_xlabel("log time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def summary(doc: dict) -> str:
    """The human summary of one report document."""
    lines = [f"{doc['log']} ({doc['format']}{', ' + doc['read']['firmware'] if doc['read'].get('firmware') else ''}): "
             f"{doc['duration_s']:.1f} s, {doc['messages']} messages read, {doc['bad_messages']} corrupt"]
    c = doc["clock"]
    clock = f"  log time 0 = boot {c['t0_boot_s']:.3f} s" if c["t0_boot_s"] is not None else "  log time 0 = first message"
    if c["t0_utc"]:
        clock += f", {c['t0_utc']} (UNIX {c['t0_unix_s']:.3f})"
    lines.append(clock)
    if c["backwards_timestamps"]:
        lines.append(f"  {len(c['backwards_timestamps'])} timestamps went backwards (time continued from the previous one)")
    if doc["unreadable"]:
        lines.append(f"  could not read the whole log: {doc['unreadable']}")
    armed = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in doc["armed"]) or "never"
    lines.append(f"  armed: {armed}; attitude at {doc['attitude_rate_hz'] or 0:.1f} Hz")
    outside = [i for i in doc["intervals"] if i["kind"] == "outside"]
    near = [i for i in doc["intervals"] if i["kind"] == "near"]
    armed_out = [i for i in outside if i["armed"]]
    lines.append(f"  outside the envelope while armed: {len(armed_out)} intervals "
                 f"({len(outside) - len(armed_out)} more while disarmed); near it: {len(near)} intervals")
    for i in armed_out:
        q = [math.nan if v is None else v for v in i["qois_at_peak"]]
        verdict = (f"flagged by '{i['alarm']['kind']}' at {i['alarm']['t_s']:.2f} s" if i.get("flagged")
                   else f"not flagged: {i['why']}")
        lines.append(f"    {i['start_s']:8.2f}-{i['end_s']:8.2f} s  margin {i['min_margin']:+.2f} at {i['peak_s']:.2f} s "
                     f"(p {q[0]:+.2f}, phi_dot {q[1]:+.2f}, theta_dot {q[2]:+.2f} rad/s)  {verdict}")
    sent = [a for a in doc["alarms"] if a["sent"]]
    kinds = Counter(a["kind"] for a in sent)
    lines.append(f"  alarms: {len(sent)} sent ({', '.join(f'{k} {n}' for k, n in kinds.most_common()) or 'none'}), "
                 f"{len(doc['alarms']) - len(sent)} not sent (disarmed or rate-limited)")
    shown = [a for a in sent if a["kind"] != "stale"][:SUMMARY_ALARMS]
    for a in shown:
        lines.append(f"    {a['t_s']:8.2f} s  {a['kind']:<10} {a['text']}")
    if doc["decisions"]:
        lines.append("  setpoints: " + ", ".join(f"{k} {n}" for k, n in sorted(doc["decisions"].items())))
    for note in doc["notes"]:
        lines.append(f"  note: {note}")
    return "\n".join(lines)


def write_index(docs: list[dict], folder) -> Path:
    """``index.json`` and ``index.md`` in ``folder``: one line per replayed log."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rows = [{"log": d["log"], "report": f"{Path(d['log']).stem}/report.json", "duration_s": d["duration_s"],
             "bad_messages": d["bad_messages"], "outside_armed": sum(1 for i in d["intervals"] if i["kind"] == "outside" and i["armed"]),
             "alarms_sent": sum(1 for a in d["alarms"] if a["sent"]), "unreadable": d["unreadable"]} for d in docs]
    (folder / "index.json").write_text(json.dumps({"reports": rows}, indent=1) + "\n")
    md = ["| log | duration (s) | corrupt | outside (armed) | alarms sent | report |", "|---|---|---|---|---|---|"]
    md += [f"| {r['log']} | {r['duration_s']} | {r['bad_messages']} | {r['outside_armed']} | {r['alarms_sent']} | "
           f"[{r['report']}]({r['report']}) |" for r in rows]
    path = folder / "index.md"
    path.write_text("\n".join(md) + "\n")
    return path
