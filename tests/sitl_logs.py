"""sitl_mock flights as logs, for the replay and refine tests.

``merged_tlog`` flies a scenario in lockstep and returns one .tlog as a recorder on the companion's
link sees it: what the vehicle sent (its ``--record``) and, in order, the setpoints its scripted
companion flew (from the ground truth). ``exploration_scenario`` is a seeded offboard flight that
visits fast body-rate commands at many attitudes, for a vehicle whose rate loop may saturate.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml
from test_flightlog import raw_tlog, write_tlog


def merged_tlog(scenario: Path, tmp_path: Path, seed: int = 5, name: str = "merged") -> Path:
    """A lockstep flight of ``scenario`` as one .tlog (vehicle messages and the companion's setpoints)."""
    from pymavlink.dialects.v20 import common as mavlink

    truth, tlog = tmp_path / f"{name}-truth.jsonl", tmp_path / f"{name}-run.tlog"
    subprocess.run([sys.executable, "-m", "sitl_mock", "--lockstep", "--scenario", str(scenario), "--seed", str(seed),
                    "--truth", str(truth), "--record", str(tlog)], check=True, capture_output=True, timeout=600)
    setpoints = [r for r in map(json.loads, truth.read_text().splitlines()) if r["kind"] == "setpoint"]
    codec = mavlink.MAVLink(None)
    merged, i = [], 0
    for ts, buf in raw_tlog(tlog):
        while i < len(setpoints) and setpoints[i]["t_s"] <= ts:
            r = setpoints[i]
            i += 1
            codec.srcSystem, codec.srcComponent = r["sysid"], r["compid"]
            f = r["fields"]
            msg = codec.set_attitude_target_encode(f["time_boot_ms"], f["target_system"], f["target_component"],
                                                   f["type_mask"], f["q"], f["body_roll_rate"], f["body_pitch_rate"],
                                                   f["body_yaw_rate"], f["thrust"])
            merged.append((r["t_s"], msg.pack(codec)))
        merged.append((ts, buf))
    path = tmp_path / f"{name}.tlog"
    write_tlog(path, merged)
    return path


def exploration_scenario(path: Path, seed: int, duration_s: float = 120.0, rate_limit_rad_s: float | None = 2.0,
                         max_rate_rad_s: float = 4.0) -> Path:
    """Write a scenario: blocks of a random tilt (attitude setpoint, 0.8 s), a random body-rate
    command ``c`` (0.5 s) that turns the vehicle back through level, and ``-c`` (0.5 s) that returns
    it; ``rate_limit_rad_s`` clips the vehicle's rate loop (sitl_mock's ``vehicle.rate_limit_rad_s``)."""
    rng = np.random.default_rng(seed)
    segments = [{"start_s": 0.2, "end_s": 1.5, "type_mask": 0, "thrust": 0.5}]
    t = 1.5
    while t + 1.8 <= duration_s:
        roll0, pitch0 = rng.uniform(-0.45, 0.45, 2)
        yaw0 = float(rng.uniform(-3.0, 3.0))
        segments.append({"start_s": round(t, 3), "end_s": round(t + 0.8, 3), "type_mask": 0, "thrust": 0.5,
                         "roll_rad": float(roll0), "pitch_rad": float(pitch0), "yaw_rad": yaw0})
        p = -math.copysign(rng.uniform(0.3, max_rate_rad_s), roll0)
        q = -math.copysign(rng.uniform(0.3, max_rate_rad_s), pitch0)
        r = float(rng.uniform(-max_rate_rad_s, max_rate_rad_s))
        for k, sign in ((0.8, 1.0), (1.3, -1.0)):
            segments.append({"start_s": round(t + k, 3), "end_s": round(t + k + 0.5, 3), "type_mask": 128, "thrust": 0.5,
                             "p_rad_s": sign * p, "q_rad_s": sign * q, "r_rad_s": sign * r})
        t += 1.8
    doc = {"name": f"exploration_seed{seed}", "seed": seed, "duration_s": duration_s,
           "vehicle": {"autopilot": "px4", "rate_limit_rad_s": rate_limit_rad_s, "rate_time_constant_s": [0.05, 0.05, 0.1]},
           "telemetry": {"attitude_rate_hz": 100},
           "offboard": {"sender_sysid": 255, "sender_compid": 190, "rate_hz": 50, "arm_s": 0.5, "mode_s": 0.6,
                        "mode": "OFFBOARD", "segments": segments}}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def saturated_truth_valid(envelope, a: np.ndarray, rate_limit_rad_s: float = 2.0) -> np.ndarray:
    """The saturating vehicle's truth at inputs ``a`` (attitude, commanded Euler rates): once its rate
    loop settles, it flies the commanded body rates clipped to ``rate_limit_rad_s``, so its QoIs
    are those of the clipped rates. Uses sitl_mock's own kinematics (the oracle's)."""
    from sitl_mock.vehicle import body_to_euler_rates, euler_to_body_rates

    out = np.zeros(len(a), bool)
    for i, (phi, theta, _psi, dphi, dtheta, dpsi) in enumerate(np.asarray(a, float)):
        body = [max(-rate_limit_rad_s, min(rate_limit_rad_s, w)) for w in euler_to_body_rates(phi, theta, dphi, dtheta, dpsi)]
        e = body_to_euler_rates(phi, theta, *body)
        out[i] = bool(envelope.valid(np.array([[body[0], e[0], e[1]]]))[0])
    return out
