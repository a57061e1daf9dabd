"""``mavguard stress``'s run: the cases of `mavguard.stress` in order, one report, and its text.

The held 3.5 rad/s roll request flies a real-time sitl_mock vehicle behind a live daemon (started
as a process, ``python -m sitl_mock``: mavguard does not import it); without sitl_mock installed
that case is reported as skipped.
"""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from . import stress
from .ports import free_port
from .stress import Daemon, Pair, Peer, setpoint_message

HELD_SCENARIO = """\
name: stress_held_roll
seed: 11
vehicle: {autopilot: px4, rate_time_constant_s: [0.05, 0.05, 0.1], offboard_timeout_s: 1.0}
telemetry: {attitude_rate_hz: 100}
sensors: {gyro_noise_rad_s: 0.005, attitude_noise_rad: 0.002}
offboard: {arm_s: 0.5, mode_s: 1.5, mode: OFFBOARD, segments: []}
"""


def held_request(model, workdir: Path, box_roll_rad: float) -> dict:
    if importlib.util.find_spec("sitl_mock") is None:
        return {"skipped": "sitl_mock is not installed"}
    p_master, p_out = free_port(), free_port()
    daemon = Daemon(model, workdir, "held", f"udpin:127.0.0.1:{p_master}", f"udpin:127.0.0.1:{p_out}")
    scenario = workdir / "held.yaml"
    scenario.write_text(HELD_SCENARIO)
    sim = subprocess.Popen([sys.executable, "-m", "sitl_mock", "--connect", f"udpout:127.0.0.1:{p_master}", "--scenario",
                            str(scenario), "--duration", "60"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    client = Peer(255, 190, ("127.0.0.1", p_out))
    roll, t_hold = [], None
    try:
        t0 = time.monotonic()
        while (now := time.monotonic()) < t0 + 7.0:  # zero rates, then 3.5 rad/s roll for 2 s from 4 s
            holding = 4.0 <= now - t0 < 6.0
            if holding and t_hold is None:
                t_hold = now
            client.send(setpoint_message(client.codec, int(1000 * (now - t0)), (3.5 if holding else 0.0, 0.0, 0.0)))
            end = now + 0.02
            while time.monotonic() < end:
                roll += [(time.monotonic(), m.roll) for m in client.poll(0.005) if m.get_type() == "ATTITUDE"]
    finally:
        sim.terminate()
        sim.wait(timeout=30)
        daemon.stop()
        client.sock.close()
    decisions = [r for r in daemon.records(t_hold or 0.0) if r["event"] == "decision" and r["t_s"] < (t_hold or 0.0) + 2.0]
    kinds = [r["action"] for r in decisions if r["action"] in ("replace", "fallback")]
    sent = [r["sent"]["body_roll_rate"] for r in decisions if "sent" in r]
    held = [abs(r) for t, r in roll if t_hold is not None and t_hold <= t < t_hold + 2.5]
    return {"decisions": len(decisions), "switches_replace_fallback": sum(a != b for a, b in zip(kinds, kinds[1:])),
            "fallbacks": kinds.count("fallback"), "edge_replacements": sum(r["reason"] == "edge" for r in decisions),
            "max_roll_rad": round(max(held), 4) if held else None, "box_roll_rad": round(box_roll_rad, 4),
            "largest_command_step_rad_s": round(max((abs(a - b) for a, b in zip(sent, sent[1:])), default=0.0), 3)}


def run_stress(model_path, minutes: float, frames: int, workdir=None) -> dict:
    from .model import load_model

    box_roll = float(load_model(model_path).box.hi[0])
    work = Path(workdir or tempfile.mkdtemp(prefix="mavguard-stress-"))
    report = {"model": str(model_path), "workdir": str(work)}
    p_master, p_out = free_port(), free_port()
    daemon = Daemon(model_path, work, "plain", f"udpin:127.0.0.1:{p_master}", f"udpin:127.0.0.1:{p_out}",
                    "links:\n  vehicle_timeout_s: 1.0\n")
    pair = Pair(p_master, p_out)
    try:
        pair.probe(0, timeout_s=30.0)
        report["bad_bytes"] = stress.bad_bytes(pair, daemon, frames)
        report["faults"] = stress.faults(pair, daemon)
        report["faults"]["kill_restart"] = stress.kill_restart(pair, daemon)
    finally:
        stopped = daemon.stop()
    c = {k: stopped["counters"].get(k) for k in ("setpoints", "bad_packets")}
    bb = report["bad_bytes"]
    bb.update(crashes=int(not bb["alive"]) + int(stopped["exit"] != 0), after_restart=c)
    report["security"] = stress.security(model_path, work)
    report["held_request"] = held_request(model_path, work, box_roll)
    if minutes > 0:
        report["soak"] = stress.soak(model_path, work, minutes)
    return report


def format_report(r: dict) -> str:
    bb, f = r["bad_bytes"], r["faults"]
    lines = ["mavguard stress", "bad bytes:"]
    for link in ("offboard", "vehicle"):
        b = bb[link]
        lines.append(f"  {link} link: {b['frames']} frames tried ({b['malformed']} malformed), probes lost {b['probes_lost']}, "
                     f"{b['seconds']} s")
    malformed = bb["offboard"]["malformed"] + bb["vehicle"]["malformed"]
    lines.append(f"  crashes {bb['crashes']}; unchecked setpoints at the vehicle {bb['unchecked_at_vehicle']}; bad packets "
                 f"counted {bb['bad_packets_counted']} (of {malformed} malformed sent), "
                 f"unknown ids {bb['unknown_ids']}, MAVLink 1 frames {bb['mavlink1']}")
    lines.append("faults:")
    for name in ("telemetry_stops", "udp_link_lost", "flood", "kill_restart"):
        lines.append(f"  {name}: " + ", ".join(f"{k} {v}" for k, v in f[name].items()))
    s = r["security"]
    lines.append("security (signed TCP daemon, allow-list 255:190):")
    for kind, a in s["attacks"].items():
        lines.append(f"  {kind}: refused {a['refused']}/{a['tried']} ({100 * a['rate']:.0f} %)")
    lines.append("  tcp_link_drop: " + ", ".join(f"{k} {v}" for k, v in s["tcp_link_drop"].items()))
    lines.append("held 3.5 rad/s roll request (real-time sitl_mock): "
                 + ", ".join(f"{k} {v}" for k, v in r["held_request"].items()))
    if "soak" in r:
        lines.append("soak: " + ", ".join(f"{k} {v}" for k, v in r["soak"].items()))
    return "\n".join(lines)


def main_report(args) -> int:
    report = run_stress(args.model, args.minutes, args.frames)
    print(json.dumps(report) if args.json else format_report(report))
    return 0 if _ok(report) else 1


def _ok(r: dict) -> bool:
    bb = r["bad_bytes"]
    attacks = r["security"]["attacks"].values()
    soak = r.get("soak")
    soak_ok = soak is None or (soak["setpoints_received"] == soak["decisions_logged"] and abs(soak["end_vs_warm_pct"]) <= 5.0)
    return bb["crashes"] == 0 and bb["unchecked_at_vehicle"] == 0 and all(a["rate"] == 1.0 for a in attacks) and soak_ok \
        and not math.isnan(float(bb["offboard"]["frames"]))
