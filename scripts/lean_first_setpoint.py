"""``mavguard run`` on the companion computer's install: resident memory and time to the first forwarded setpoint.

Run it with the Python of a venv that has only ``pip install mavguard`` (scripts/lean_install_check.sh
makes one); it starts the installed ``mavguard-sim`` and ``mavguard run`` from that venv's bin/ and
plays the offboard program itself:

1. loads the selector's compiled loops once, so numba's cache is warm (as on a vehicle that has
   run mavguard before);
2. per run: starts ``mavguard-sim`` (real time, the nominal scenario) and ``mavguard run`` between
   it and a UDP socket of its own, sends HEARTBEAT and a calm body-rate setpoint (0.1 rad/s roll,
   a fresh ``time_boot_ms`` tag each) every 20 ms, and watches the simulator's ground-truth file
   for the first setpoint the vehicle received with the rates it sent (forwarded unchanged);
3. reads ``VmRSS`` and ``VmHWM`` of the ``mavguard run`` process from ``/proc/PID/status`` right
   then, and again after 3 s more of setpoints at 50 Hz;
4. prints one line per run and the median (``--json``: one JSON document).

It measures; it asserts nothing (not part of ``make test``).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mavguard  # noqa: F401  (MAVLink 2 before pymavlink)
from mavguard.ports import free_port
from pymavlink.dialects.v20 import ardupilotmega as mavlink

BIN = Path(sys.executable).parent
RATES = (0.1, 0.0, 0.0)


def _status_kb(pid: int) -> dict:
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0])
    return out


def _arrived(truth: Path, sent: set) -> tuple[bool, bool]:
    """Whether any of our setpoints reached the vehicle (forwarded, replaced or the fallback), and
    whether one reached it unchanged (forwarded)."""
    anything = False
    for line in truth.read_text().splitlines() if truth.exists() else []:
        try:
            r = json.loads(line)
        except ValueError:  # a line being written
            continue
        if r.get("kind") == "setpoint" and r.get("source") == "link" and r["fields"].get("time_boot_ms") in sent:
            anything = True
            if all(abs(r[k] - v) < 1e-6 for k, v in zip(("p_rad_s", "q_rad_s", "r_rad_s"), RATES)):  # float32 on the wire
                return True, True
    return anything, False


def one_run(model: str, scenario: str, workdir: Path, timeout_s: float = 120.0) -> dict:
    p_sim, p_out = free_port(), free_port()
    truth = workdir / f"truth-{p_sim}.jsonl"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    sim = subprocess.Popen([str(BIN / "mavguard-sim"), "--connect", f"udpin:127.0.0.1:{p_sim}", "--scenario", scenario,
                            "--truth", str(truth)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    t0 = time.monotonic()
    guard = subprocess.Popen([str(BIN / "mavguard"), "run", "--master", f"udpout:127.0.0.1:{p_sim}", "--out",
                              f"udpin:127.0.0.1:{p_out}", "--model", model, "--quiet"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    off = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    off.bind(("127.0.0.1", 0))
    off.setblocking(False)
    codec = mavlink.MAVLink(None, 255, 190)

    def send(msg):
        off.sendto(msg.pack(codec), ("127.0.0.1", p_out))
        codec.seq = (codec.seq + 1) % 256

    sent, tag, first_s, first, later, steady_until, any_s = set(), 1, None, None, None, None, None
    try:
        while time.monotonic() - t0 < timeout_s:
            if guard.poll() is not None:
                raise RuntimeError(f"mavguard run exited {guard.returncode}: {guard.stderr.read().decode()[-2000:]}")
            send(codec.heartbeat_encode(18, 8, 0, 0, 4))
            send(codec.set_attitude_target_encode(tag, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], *RATES, 0.5))
            sent.add(tag)
            tag += 1
            try:
                while off.recv(65535):  # what mavguard forwards from the vehicle: not needed here
                    pass
            except BlockingIOError:
                pass
            if first_s is None:
                anything, forwarded = _arrived(truth, sent)
                if anything and any_s is None:
                    any_s = time.monotonic() - t0
            if first_s is None and forwarded:
                first_s = time.monotonic() - t0
                first = _status_kb(guard.pid)
                steady_until = time.monotonic() + 3.0
            if first_s is not None and time.monotonic() >= steady_until:
                later = _status_kb(guard.pid)
                break
            time.sleep(0.02)
        if first_s is None:
            raise RuntimeError(f"no setpoint reached the vehicle in {timeout_s} s")
    finally:
        for proc in (guard, sim):
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        off.close()
    return {"first_forwarded_s": round(first_s, 3), "first_arrived_s": round(any_s, 3), "rss_mb_at_first": round(first["VmRSS"] / 1024, 1),
            "rss_mb_after_3s": round(later["VmRSS"] / 1024, 1), "peak_rss_mb": round(later["VmHWM"] / 1024, 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="a model file (format version 2)")
    ap.add_argument("--scenario", required=True, help="a mavguard-sim scenario, e.g. config/scenarios/nominal.yaml")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    t = time.monotonic()
    subprocess.run([sys.executable, "-c", "from mavguard import loops; loops.warm()"], check=True)
    warm_s = time.monotonic() - t
    runs = []
    with tempfile.TemporaryDirectory() as d:
        for _ in range(args.runs):
            runs.append(one_run(args.model, args.scenario, Path(d)))
            if not args.json:
                print("run {}: first forwarded setpoint {first_forwarded_s:.2f} s after start (the first to reach the "
                      "vehicle at all: {first_arrived_s:.2f} s); VmRSS {rss_mb_at_first} MB "
                      "then, {rss_mb_after_3s} MB 3 s later (peak {peak_rss_mb} MB)".format(len(runs), **runs[-1]),
                      flush=True)
    summary = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    doc = {"mavguard": mavguard.__file__, "python": sys.version.split()[0], "warm_cache_s": round(warm_s, 2), "runs": runs,
           "median": summary, "machine": {"cpus": os.cpu_count(), "load_1min": round(os.getloadavg()[0], 2)}}
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"median: first forwarded setpoint {summary['first_forwarded_s']:.2f} s; VmRSS {summary['rss_mb_at_first']} MB "
              f"(3 s later {summary['rss_mb_after_3s']} MB); mavguard from {doc['mavguard']}; "
              f"load {doc['machine']['load_1min']} on {doc['machine']['cpus']} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
