"""``mavguard bench``: how fast the filter and the detector decide, and what mavguard adds end to end.

1. Decision latency: ``Monitor.on_message`` on Table-1-style setpoints (body rates uniform in the
   model's box at a measured attitude), the filter with the configured ``D`` (64 by default);
   reported over all requests and over the ones that needed the selector, after ``WARMUP``
   untimed ones (as for 2.). Beside the wall-clock times, the same decisions' CPU time on this
   thread (``decision_cpu_us``): a shared machine's preemptions stretch the wall clock's tail, not
   the CPU time, so the two together say whether a slow p99 is our work or the machine's.
2. Detector latency: ``Monitor.on_message`` on an ATTITUDE sample while armed and streaming
   (Kalman step, QoIs, critic, eq. 16).
3. End to end over UDP loopback: a vehicle and an offboard peer in this process, the proxy in a
   child process (``python -m mavguard.serve``); each setpoint's time from the offboard socket to
   the vehicle socket, through a pass-through proxy (the same event loop, ``PassThrough`` forwarding
   everything) and through mavguard, in the same run with the same traffic.
   ``end_to_end_added_us`` is mavguard's percentile minus the pass-through's.
"""

from __future__ import annotations

import os
import select
import socket
import subprocess
import sys
import time

import numpy as np

from .config import DaemonConfig
from .monitor import Monitor, MonitorSettings
from .ports import free_port


def _pct(samples_s) -> dict:
    us = np.asarray(samples_s, float) * 1e6
    return {"p50": round(float(np.percentile(us, 50)), 1), "p99": round(float(np.percentile(us, 99)), 1),
            "max": round(float(us.max()), 1), "n": int(us.size)}


def _flying_monitor(model, config):
    mon = Monitor(model, MonitorSettings.of(config))
    mon.on_message({"mavpackettype": "HEARTBEAT", "type": 2, "autopilot": 12, "base_mode": 128, "custom_mode": 6 << 16,
                    "src_system": 1, "src_component": 1}, 0.0)
    return mon


def _attitude(ms, roll, pitch, yaw, p=0.0, q=0.0, r=0.0):
    return {"mavpackettype": "ATTITUDE", "time_boot_ms": ms, "roll": roll, "pitch": pitch, "yaw": yaw,
            "rollspeed": p, "pitchspeed": q, "yawspeed": r, "src_system": 1, "src_component": 1}


def _setpoint(ms, rates):
    return {"mavpackettype": "SET_ATTITUDE_TARGET", "time_boot_ms": ms, "target_system": 1, "target_component": 1,
            "type_mask": 128, "q": [1.0, 0.0, 0.0, 0.0], "body_roll_rate": rates[0], "body_pitch_rate": rates[1],
            "body_yaw_rate": rates[2], "thrust": 0.5, "src_system": 255, "src_component": 190}


WARMUP = 200
"""Decisions made before the timed ones (first calls fill caches and the allocator's pools)."""


def decision_latency(model, config, n: int, seed: int):
    """Per-setpoint decision times (s, wall clock and this thread's CPU time), and which ones went
    through the selector."""
    mon = _flying_monitor(model, config)
    rng = np.random.default_rng(seed)
    box = model.box
    m = n + WARMUP
    angles = rng.uniform(box.lo[:3] * 0.8, box.hi[:3] * 0.8, size=(m, 3))
    rates = rng.uniform(box.lo[3:], box.hi[3:], size=(m, 3))
    times, cpu, selected = np.empty(m), np.empty(m), np.zeros(m, bool)
    clock, cpu_clock = time.perf_counter, time.thread_time
    for k in range(m):
        t_s = 0.01 * (k + 1)
        mon.on_message(_attitude(int(t_s * 1000), *angles[k]), t_s)
        msg = _setpoint(k, rates[k])
        t0 = clock()
        c0 = cpu_clock()
        out = mon.on_message(msg, t_s, "offboard")
        cpu[k] = cpu_clock() - c0
        times[k] = clock() - t0
        selected[k] = out[0].action != "forward"
    return times[WARMUP:], cpu[WARMUP:], selected[WARMUP:], dict(mon.counters)


def detector_latency(model, config, n: int, seed: int):
    mon = _flying_monitor(model, config)
    rng = np.random.default_rng(seed)
    times = np.empty(n + WARMUP)
    clock = time.perf_counter
    for k in range(n + WARMUP):
        t_s = 0.01 * (k + 1)
        if k % 2 == 0:
            mon.on_message(_setpoint(k, (0.1, -0.05, 0.0)), t_s, "offboard")
        msg = _attitude(int(t_s * 1000), 0.001 * k % 0.3, 0.0, 0.0, 0.1 + rng.normal(0, 0.005), -0.05, 0.0)
        t0 = clock()
        mon.on_message(msg, t_s)
        times[k] = clock() - t0
    return times[WARMUP:]


# ---------------------------------------------------------------------- end to end over UDP

def _proxy(args: list[str]) -> subprocess.Popen:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "mavguard.serve", *args], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def end_to_end(mode: str, model_path: str, config_path: str | None, requests: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Seconds from the offboard socket to the vehicle socket for each request that arrived."""
    import mavguard  # noqa: F401  (MAVLink 2)
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    p_master, p_out = free_port(), free_port()
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.bind(("127.0.0.1", p_master))
    off = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    off.bind(("127.0.0.1", 0))
    proc = _proxy([mode, str(p_master), str(p_out), model_path, config_path or ""])
    vc, oc, rx = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 255, 190), mavlink.MAVLink(None)
    rx.robust_parsing = True

    def pack(codec, msg):
        buf = msg.pack(codec)
        codec.seq = (codec.seq + 1) % 256
        return buf

    try:
        deadline = time.monotonic() + 30.0
        ready = select.select([veh], [], [], 30.0)[0]
        if not ready:
            raise RuntimeError(f"the {mode} proxy did not start: {proc.stderr.read() if proc.poll() is not None else ''}")
        _, proxy_addr = veh.recvfrom(65535)
        veh.setblocking(False)
        veh.sendto(pack(vc, vc.heartbeat_encode(2, 12, 128, 6 << 16, 4)), proxy_addr)
        while time.monotonic() < deadline:  # the offboard side is heard once the proxy forwards to it
            off.sendto(pack(oc, oc.heartbeat_encode(18, 8, 0, 0, 4)), ("127.0.0.1", p_out))
            if select.select([off], [], [], 0.1)[0]:
                break
        sent, got = {}, {}
        for k, rates in enumerate(requests):
            a = angles[k]
            att = pack(vc, vc.attitude_encode(10 * k, a[0], a[1], a[2], 0.0, 0.0, 0.0))
            buf = pack(oc, oc.set_attitude_target_encode(k + 1, 1, 1, 128, [1, 0, 0, 0], *rates, 0.5))
            # the worst case for the filter: the setpoint right behind a fresh ATTITUDE
            veh.sendto(att, proxy_addr)
            sent[k + 1] = time.perf_counter()
            off.sendto(buf, ("127.0.0.1", p_out))
            end = time.perf_counter() + 0.01  # 100 Hz, as a fast offboard loop
            while time.perf_counter() < end:
                if not select.select([veh], [], [], max(0.0, end - time.perf_counter()))[0]:
                    break
                data, _ = veh.recvfrom(65535)
                t = time.perf_counter()
                for msg in rx.parse_buffer(data) or []:
                    if msg.get_type() == "SET_ATTITUDE_TARGET" and msg.time_boot_ms in sent:
                        got.setdefault(msg.time_boot_ms, t - sent[msg.time_boot_ms])
            time.sleep(max(0.0, end - time.perf_counter()))
        return np.array(list(got.values()))
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
        veh.close()
        off.close()


def run_bench(model, config: DaemonConfig, model_path: str, n: int = 2000, seed: int = 0, config_path: str | None = None) -> dict:
    times, cpu, selected, counters = decision_latency(model, config, n, seed)
    det = detector_latency(model, config, n, seed)
    rng = np.random.default_rng(seed + 1)
    m = max(200, n // 4)
    requests = rng.uniform(model.box.lo[3:], model.box.hi[3:], size=(m, 3))
    angles = rng.uniform(model.box.lo[:3] * 0.8, model.box.hi[:3] * 0.8, size=(m, 3))
    passthrough = end_to_end("passthrough", model_path, config_path, requests, angles)
    guarded = end_to_end("mavguard", model_path, config_path, requests, angles)
    p_pass, p_guard = _pct(passthrough), _pct(guarded)
    return {
        "model": str(model_path),
        "candidates_D": config.filter.candidates,
        "support_vectors": int(len(model.svm.support_vectors)),
        "decision_us": _pct(times),
        "decision_selector_us": _pct(times[selected]) if selected.any() else None,
        "decision_cpu_us": _pct(cpu),
        "selector_share": round(float(selected.mean()), 3),
        "detector_us": _pct(det),
        "passthrough_us": {"p50": p_pass["p50"], "p99": p_pass["p99"], "n": p_pass["n"]},
        "mavguard_us": {"p50": p_guard["p50"], "p99": p_guard["p99"], "n": p_guard["n"]},
        "end_to_end_added_us": {"p50": round(p_guard["p50"] - p_pass["p50"], 1), "p99": round(p_guard["p99"] - p_pass["p99"], 1)},
        "counters": {k: counters[k] for k in ("forwarded", "replaced", "fallback")},
        "machine": {"cpus": os.cpu_count(), "load_1min": round(os.getloadavg()[0], 2)},
    }


def format_report(r: dict) -> str:
    def line(name, p):
        extra = f"  max {p['max']:8.1f}" if "max" in p else ""
        return f"  {name:<34} p50 {p['p50']:8.1f}  p99 {p['p99']:8.1f}{extra}  (us)"

    out = [f"mavguard bench: {r['model']} ({r['support_vectors']} support vectors, D = {r['candidates_D']})",
           line("filter decision, all setpoints", r["decision_us"]),
           line("  the same, CPU time of the thread", r["decision_cpu_us"])]
    if r["decision_selector_us"]:
        out.append(line(f"filter decision, selector ({r['selector_share']:.0%})", r["decision_selector_us"]))
    out += [line("detector, one ATTITUDE", r["detector_us"]),
            line("end to end, pass-through proxy", r["passthrough_us"]),
            line("end to end, mavguard", r["mavguard_us"]),
            line("added by mavguard", r["end_to_end_added_us"]),
            f"  machine: {r['machine']['cpus']} CPUs, load {r['machine']['load_1min']}"]
    return "\n".join(out)

