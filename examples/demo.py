"""``make demo``: mavguard between a mocked quadrotor and a scripted offboard program, in real time.

1. trains a quadrotor envelope model (or reuses ``models/quadrotor.mgm`` if it loads: one of an older
   format version is trained again);
2. starts ``mavguard-sim`` with a scenario that injects a roll-gyro fault and an ATTITUDE dropout;
3. starts ``mavguard run`` between them;
4. flies a scripted offboard client through it: calm body-rate setpoints, then safe and unsafe
   random requests, and listens for mavguard's STATUSTEXT like a ground station would;
5. prints what passed, what was replaced, what got the fallback, the fault alarm and its delay
   after the injected fault, and writes a report with a plot to ``reports/demo/``.

It only drives the command-line tools and reads their files; run it from the repository root.
"""

from __future__ import annotations

import json
import math
import os
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
MODEL = ROOT / "models" / "quadrotor.mgm"
OUT = ROOT / "reports" / "demo"
SCENARIO = ROOT / "examples" / "demo_scenario.yaml"
FLIGHT_S = 24.0

import mavguard  # noqa: E402,F401  (MAVLink 2 before pymavlink)
from mavguard.ports import free_port  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402


def _tool(name: str) -> list[str]:
    exe = BIN / name
    return [str(exe)] if exe.exists() else [sys.executable, "-m", {"mavguard": "mavguard.cli", "mavguard-sim": "sitl_mock",
                                                                   "mavguard-train": "training.cli"}[name]]


def train() -> None:
    if MODEL.exists():
        from mavguard.errors import ModelFileError
        from mavguard.model import load_model

        try:  # a file of an older format version (or a damaged one) is trained again
            load_model(MODEL)
            print(f"model: reusing {MODEL.relative_to(ROOT)}")
            return
        except ModelFileError as exc:
            print(f"model: not reusing it: {exc}")
    print("model: training (mavguard-train fit --problem quadrotor --sampler sac --budget 400 --seed 0) ...", flush=True)
    t0 = time.monotonic()
    subprocess.run(_tool("mavguard-train") + ["fit", "--problem", "quadrotor", "--sampler", "sac", "--budget", "400",
                                              "--seed", "0", "--out", str(MODEL)], check=True, cwd=ROOT)
    print(f"model: written to {MODEL.relative_to(ROOT)} in {time.monotonic() - t0:.0f} s")


class Client:
    """The offboard program and the ground station in one UDP socket."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.addr = ("127.0.0.1", port)
        self.tx, self.rx = mavlink.MAVLink(None, 255, 190), mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.sim_t, self.sim_at = 0.0, None
        self.texts = []
        self.armed, self.mode = False, 0

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.tx), self.addr)
        self.tx.seq = (self.tx.seq + 1) % 256

    def pump(self, timeout: float = 0.0) -> None:
        ready = select.select([self.sock], [], [], timeout)[0]
        while ready:
            try:
                data, _ = self.sock.recvfrom(65535)
            except (BlockingIOError, ConnectionRefusedError):
                return
            for msg in self.rx.parse_buffer(data) or []:
                if msg.get_type() == "ATTITUDE":
                    self.sim_t, self.sim_at = msg.time_boot_ms / 1000.0, time.monotonic()
                elif msg.get_type() == "HEARTBEAT" and (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1):
                    self.armed, self.mode = bool(msg.base_mode & 128), (msg.custom_mode >> 16) & 0xFF
                elif msg.get_type() == "STATUSTEXT":
                    self.texts.append((time.time(), msg.severity, msg.text))

    def now(self) -> float:
        return self.sim_t + (time.monotonic() - self.sim_at) if self.sim_at is not None else -1.0


def fly(client: Client) -> dict:
    rng = np.random.default_rng(7)
    requests, tag = {}, 1
    deadline = time.monotonic() + 30.0
    while client.sim_at is None:
        if time.monotonic() > deadline:
            raise SystemExit("demo: no telemetry came through mavguard within 30 s")
        client.send(client.tx.heartbeat_encode(18, 8, 0, 0, 4))
        client.pump(0.2)
    next_hb, next_cmd = 0.0, time.monotonic() + 0.3
    while (t := client.now()) < FLIGHT_S:
        client.pump(0.0)
        if time.monotonic() >= next_hb:
            client.send(client.tx.heartbeat_encode(18, 8, 0, 0, 4))
            next_hb = time.monotonic() + 0.5
        if time.monotonic() >= next_cmd:  # arm, then OFFBOARD once setpoints stream (PX4 refuses it before)
            next_cmd = time.monotonic() + 0.3
            if not client.armed:
                client.send(client.tx.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            elif client.mode != 6:
                client.send(client.tx.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
        if 15.0 <= t < 22.0:  # random requests, about half of them outside the envelope
            rates = tuple(float(v) for v in rng.uniform(-3.5, 3.5, 3))
        else:
            rates = (0.15 * math.sin(2 * math.pi * t / 4), 0.1 * math.cos(2 * math.pi * t / 4), 0.0)
        client.send(client.tx.set_attitude_target_encode(tag, 1, 1, 128, [1, 0, 0, 0], *rates, 0.5))
        requests[tag] = (t, rates)
        tag += 1
        time.sleep(0.02)
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        client.pump(0.05)
    return requests


def report(requests: dict, texts: list, truth_path: Path, log_path: Path) -> dict:
    truth = [json.loads(line) for line in truth_path.read_text().splitlines() if line.strip()]
    log = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
    decisions = [r for r in log if r["event"] == "decision"]
    counts = {k: sum(1 for d in decisions if d["action"] == k) for k in ("forward", "replace", "fallback", "drop")}
    fault = next(r for r in truth if r["kind"] == "fault" and r["phase"] == "start" and r["fault"] == "bias")
    critical = [(t, text) for t, sev, text in texts if sev == 2]
    received = [r for r in truth if r["kind"] == "setpoint" and r["source"] == "link"]
    states = [r for r in truth if r["kind"] == "state"]
    fault_end = next((r["t_s"] for r in truth if r["kind"] == "fault" and r["phase"] == "end" and r["fault"] == "bias"), None)
    critical = [(t, text) for t, text in critical
                if fault["wall_s"] <= t <= fault["wall_s"] + ((fault_end or 1e9) - fault["t_s"]) + 0.5]
    delay = critical[0][0] - fault["wall_s"] if critical else None
    summary = {"setpoints": len(decisions), "passed": counts["forward"], "replaced": counts["replace"],
               "fallback": counts["fallback"], "dropped": counts["drop"],
               "fault": {"injected_at_s": fault["t_s"], "alarm": critical[0][1] if critical else None,
                         "delay_s": None if delay is None else round(delay, 3)},
               "alarms_received": len(texts), "invalid_at_vehicle": _invalid(received, states),
               "report": str(OUT.relative_to(ROOT))}
    try:
        _plot(requests, received, states, fault, critical, OUT / "demo.png")
        summary["plot"] = str((OUT / "demo.png").relative_to(ROOT))
    except ImportError:
        summary["plot"] = None
    (OUT / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _invalid(received, states) -> int | None:
    """Setpoints that reached the vehicle and are outside the envelope under the noise-free truth."""
    try:
        from training.problems import get_problem
    except ImportError:
        return None
    from mavguard.kinematics import body_to_euler_rates

    times = [s["t_s"] for s in states]
    problem, rows = get_problem("quadrotor"), []
    for r in received:
        tr = states[max(0, int(np.searchsorted(times, r["t_s"], side="right")) - 1)]["true"]
        rates = [0.0 if r["type_mask"] & bit else r[k] for bit, k in ((1, "p_rad_s"), (2, "q_rad_s"), (4, "r_rad_s"))]
        rows.append([tr["roll_rad"], tr["pitch_rad"], tr["yaw_rad"], *body_to_euler_rates(tr["roll_rad"], tr["pitch_rad"], *rates)])
    a = np.array(rows, float)
    return int(np.sum(problem.box.contains(a) & ~problem.true_valid(a)))


def _plot(requests, received, states, fault, critical, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    req = np.array([(t, r[0]) for t, r in requests.values()])
    ax1.plot(req[:, 0], req[:, 1], ".", ms=2, color="0.6", label="requested roll rate")
    by = {"forwarded": [], "mavguard": []}
    for r in received:
        by["forwarded" if r["sysid"] == 255 else "mavguard"].append((r["t_s"], r["p_rad_s"]))
    for name, colour in (("forwarded", "tab:blue"), ("mavguard", "tab:red")):
        if by[name]:
            a = np.array(by[name])
            ax1.plot(a[:, 0], a[:, 1], ".", ms=3, color=colour, label=f"reached the vehicle ({name})")
    ax1.axhline(2.5, color="k", lw=0.5)
    ax1.axhline(-2.5, color="k", lw=0.5)
    ax1.set_ylabel("roll rate (rad/s)")
    ax1.legend(loc="upper left", fontsize=8)
    st = np.array([(s["t_s"], s["true"]["roll_rad"]) for s in states])
    ax2.plot(st[:, 0], st[:, 1], lw=1, label="true roll")
    ax2.axvline(fault["t_s"], color="tab:orange", label="gyro fault injected")
    if critical:
        ax2.axvline(fault["t_s"] + (critical[0][0] - fault["wall_s"]), color="tab:red", ls="--", label="CRITICAL alarm")
    ax2.set_xlabel("simulator time (s)")
    ax2.set_ylabel("roll (rad)")
    ax2.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    os.chdir(ROOT)
    OUT.mkdir(parents=True, exist_ok=True)
    MODEL.parent.mkdir(parents=True, exist_ok=True)
    train()
    # the filter's compiled loops, built here on a first run (seconds) so that the daemon loads
    # them from numba's cache at its start: the vehicle's clock starts with mavguard-sim below
    from mavguard import loops

    t0 = time.monotonic()
    loops.warm()
    if time.monotonic() - t0 > 1.0:
        print(f"filter: compiled its inner loops in {time.monotonic() - t0:.0f} s (once; cached for later runs)")
    truth, log = OUT / "truth.jsonl", OUT / "decisions.jsonl"
    for f in (truth, log):
        f.unlink(missing_ok=True)
    p_sim, p_out = free_port(), free_port()
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    sim = subprocess.Popen(_tool("mavguard-sim") + ["--connect", f"udpin:127.0.0.1:{p_sim}", "--scenario", str(SCENARIO),
                                                   "--truth", str(truth)], env=env, stderr=subprocess.DEVNULL)
    guard = subprocess.Popen(_tool("mavguard") + ["run", "--master", f"udpout:127.0.0.1:{p_sim}", "--out",
                                                 f"udpin:127.0.0.1:{p_out}", "--model", str(MODEL), "--log", str(log)], env=env)
    client = Client(p_out)
    try:
        print(f"flying {FLIGHT_S:.0f} s: mavguard-sim <-> mavguard run <-> scripted offboard client ...", flush=True)
        requests = fly(client)
    finally:
        for proc in (guard, sim):
            proc.terminate()
        for proc in (guard, sim):
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
    s = report(requests, client.texts, truth, log)
    print(f"\nsetpoints {s['setpoints']}: passed {s['passed']}, replaced {s['replaced']}, fallback {s['fallback']}, "
          f"dropped {s['dropped']}")
    f = s["fault"]
    if f["alarm"]:
        print(f"gyro fault injected at t = {f['injected_at_s']:.1f} s -> CRITICAL '{f['alarm']}' at the ground station "
              f"{f['delay_s'] * 1000:.0f} ms later")
    else:
        print(f"gyro fault injected at t = {f['injected_at_s']:.1f} s -> no CRITICAL alarm while it lasted")
    if s["invalid_at_vehicle"] is not None:
        print(f"setpoints that reached the vehicle outside the true envelope: {s['invalid_at_vehicle']}")
    print(f"{s['alarms_received']} STATUSTEXT alarms received; report: {s['report']}/ (summary.json, decisions.jsonl, "
          f"truth.jsonl{', demo.png' if s['plot'] else ''})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
