"""``mavguard stress``: the reliability suite at scale against live ``mavguard run`` processes.

It starts daemons on loopback and plays the vehicle and the companion itself, over real UDP and
TCP with pymavlink's encoding, and reads the figures from the daemons' decision logs (their clock
is ``time.monotonic``, the same as ours):

- bad bytes (`mavguard.frames`) on both links, in batches, each batch followed by a probe that
  must come through: frames tried, crashes, malformed frames counted as bad, unchecked setpoints
  at the vehicle (every bad frame carries a 3.5 rad/s roll request);
- faults: telemetry stops, the vehicle link lost over UDP and dropped over TCP, a 10x setpoint
  flood, the daemon killed and restarted: time to detect and the action taken;
- security on a signed daemon with an allow-list: the refusal rate of each attack;
- the held 3.5 rad/s roll request over a real-time sitl_mock vehicle (when it is installed): the
  largest roll and the switches between replacement and fallback;
- a soak at 100 Hz setpoints and 250 Hz telemetry: resident memory at start, warm and at the end,
  decisions logged against setpoints received.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .frames import MALFORMED, FrameSource, mavlink1
from .ports import free_port
from .signing import initial_timestamp, setup

KEY = "mavguard-stress-key"
ATTACKS = ("unsigned", "bad_signature", "replayed", "old_timestamp", "tampered_link_id", "mavlink1", "not_allowed")
HB = (2, 12, 129, 6 << 16, 4)  # quadrotor, PX4, armed, OFFBOARD, active


class Peer:
    """A UDP MAVLink endpoint: ``send`` packs and sends, ``poll`` parses what came."""

    def __init__(self, system, component, addr=None, key: bytes | None = None, link_id: int = 7):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.addr, self.codec = addr, mavlink.MAVLink(None, system, component)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        if key is not None:
            setup(self.codec, key, link_id, set())

    def send(self, msg) -> bytes:
        buf = msg.pack(self.codec)
        self.codec.seq = (self.codec.seq + 1) % 256
        self.raw(buf)
        return buf

    def raw(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.addr)
        except (BlockingIOError, ConnectionRefusedError):
            pass

    def poll(self, timeout_s=0.0) -> list:
        out = []
        while select.select([self.sock], [], [], timeout_s)[0]:
            timeout_s = 0.0
            try:
                data, _ = self.sock.recvfrom(65535)
            except (BlockingIOError, ConnectionRefusedError):
                break
            out += [m for m in self.rx.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        return out


class Daemon:
    """A ``mavguard run`` process and its decision log."""

    def __init__(self, model, workdir: Path, name: str, master: str, out: str, config: str = ""):
        self.log, cfg = workdir / f"{name}.jsonl", workdir / f"{name}.yaml"
        cfg.write_text("alarms:\n  min_interval_s: 0.0\nlog:\n  counters_interval_s: 1.0\n" + config)
        self.args = [sys.executable, "-m", "mavguard.cli", "run", "--master", master, "--out", out, "--model", str(model),
                     "--config", str(cfg), "--log", str(self.log), "--quiet"]
        self.start()

    def start(self, timeout_s: float = 120.0) -> None:
        n = len(self.records())
        self.proc = subprocess.Popen(self.args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     env=dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1"))
        deadline = time.monotonic() + timeout_s
        while not any(r["event"] == "start" for r in self.records()[n:]):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"mavguard run did not start: {self.proc.stderr.read().decode()[-500:]}")
            time.sleep(0.05)

    def records(self, since_s: float = -math.inf) -> list[dict]:
        if not self.log.exists():
            return []
        out = []
        for line in self.log.read_text().splitlines():
            try:
                r = json.loads(line)
            except ValueError:  # a line being written
                continue
            if r.get("t_s", 0.0) >= since_s:
                out.append(r)
        return out

    def rss_mb(self) -> float:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
        return math.nan

    def stop(self) -> dict:
        """SIGTERM; the exit status and the last counters."""
        if self.proc.poll() is None:
            self.proc.terminate()
        code = self.proc.wait(timeout=60)
        self.proc.stderr.close()
        counters = [r for r in self.records() if r["event"] == "counters"]
        return {"exit": code, "counters": counters[-1]["counters"] if counters else {}}


def setpoint_message(codec, tag, rates, mask=128):
    return codec.set_attitude_target_encode(tag, 1, 1, mask, [1.0, 0.0, 0.0, 0.0], *rates, 0.5)


class Pair:
    """Our vehicle (UDP, to the daemon's master) and companion (to its out) around one daemon."""

    def __init__(self, p_master: int, p_out: int, key: bytes | None = None):
        self.vehicle = Peer(1, 1, ("127.0.0.1", p_master))
        self.client = Peer(255, 190, ("127.0.0.1", p_out), key=key)
        self.k = 0
        self.probes = 0
        """Setpoints the probes sent (each is resent until it comes through)."""
        self.at_vehicle: list = []

    def tick(self, roll=0.0, heartbeat=True) -> None:
        self.k += 1
        if heartbeat:
            self.vehicle.send(self.vehicle.codec.heartbeat_encode(*HB))
        self.vehicle.send(self.vehicle.codec.attitude_encode(self.k, roll, 0.0, 0.0, 0.0, 0.0, 0.0))

    def collect(self, timeout_s=0.0) -> list:
        got = [m for m in self.vehicle.poll(timeout_s) if m.get_type() == "SET_ATTITUDE_TARGET"]
        self.at_vehicle += got
        self.client.poll(0.0)
        return got

    def probe(self, tag: int, timeout_s: float = 5.0) -> bool:
        """A safe setpoint, resent until it reaches the vehicle: the daemon has read all before it."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.tick()
            self.client.send(setpoint_message(self.client.codec, tag, (0.05, 0.0, 0.0)))
            self.probes += 1
            if any(m.time_boot_ms == tag for m in self.collect(0.05)):
                return True
        return False


def bad_bytes(pair: Pair, daemon: Daemon, frames: int, batch: int = 200) -> dict:
    sources = {"offboard": (FrameSource(lambda c, n: setpoint_message(c, 10_000_000 + n % 1_000_000, (3.5, 0.0, 0.0)), 255, 190, 1),
                            pair.client),
               "vehicle": (FrameSource(lambda c, n: c.attitude_encode(n, 1.3, 0.0, 0.0, 0.0, 0.0, 0.0), 1, 1, 2), pair.vehicle)}
    out, tag = {}, 1
    for link, (source, peer) in sources.items():
        t0, malformed, lost = time.monotonic(), 0, 0
        for i in range(0, frames, batch):
            for _ in range(min(batch, frames - i)):
                kind, data = source.next()
                malformed += kind in MALFORMED
                peer.raw(data)
            tag += 1
            lost += not pair.probe(tag)
        out[link] = {"frames": frames, "malformed": malformed, "probes_lost": lost, "seconds": round(time.monotonic() - t0, 1)}
    pair.collect(0.2)
    out["unchecked_at_vehicle"] = sum(abs(m.body_roll_rate) >= 3.4 for m in pair.at_vehicle)
    out["alive"] = daemon.proc.poll() is None
    t_end = time.monotonic()
    while time.monotonic() < t_end + 5.0 and not [r for r in daemon.records(t_end) if r["event"] == "counters"]:
        pair.probe(tag + 1)  # the next periodic counters record (every second) holds the storm's counts
        time.sleep(0.1)
    counters = [r for r in daemon.records(t_end) if r["event"] == "counters"]
    c = counters[0]["counters"] if counters else {}
    out.update(bad_packets_counted=c.get("bad_packets"), unknown_ids=c.get("unknown_ids"), mavlink1=c.get("mavlink1"))
    return out


def faults(pair: Pair, daemon: Daemon) -> dict:
    out = {}
    pair.probe(900_001)
    last = time.monotonic()  # telemetry stops here; setpoints go on at 100 Hz
    end, k = last + 0.6, 0
    while time.monotonic() < end:
        pair.client.send(setpoint_message(pair.client.codec, 910_000 + k, (0.1, 0.0, 0.0)))
        k += 1
        pair.collect(0.01)
    recs = [r for r in daemon.records(last) if r["event"] == "decision"]
    stale = [r for r in recs if r["reason"] == "stale"]
    checked = [r["attitude_age_s"] for r in recs if r["reason"] != "stale" and "attitude_age_s" in r]
    out["telemetry_stops"] = {"configured_age_s": 0.2, "first_stale_at_age_s": stale[0]["attitude_age_s"] if stale else None,
                              "oldest_checked_age_s": max(checked, default=None), "action": stale[0]["action"] if stale else None,
                              "forwarded_when_stale": sum(r["action"] == "forward" and r.get("attitude_age_s", 0) > 0.2
                                                          for r in recs)}
    pair.probe(900_002)
    last = time.monotonic()
    end = last + 1.5
    while time.monotonic() < end:  # the vehicle link goes quiet (1.0 s timeout)
        pair.collect(0.02)
    lost = [r for r in daemon.records(last) if r["event"] == "alarm" and r.get("text") == "MG vehicle link lost"]
    back_t = time.monotonic()
    pair.probe(900_003)
    back = [r for r in daemon.records(back_t) if r["event"] == "alarm" and r.get("text") == "MG vehicle link back"]
    out["udp_link_lost"] = {"timeout_s": 1.0, "detect_s": round(lost[0]["t_s"] - last, 3) if lost else None,
                            "action": "alarm, link lost" if lost else None,
                            "back_s": round(back[0]["t_s"] - back_t, 3) if back else None}
    out["flood"] = flood(pair, daemon)
    return out


def flood(pair: Pair, daemon: Daemon, seconds: float = 3.0, rate_hz: float = 1000.0) -> dict:
    """10x the normal 100 Hz from one sender, telemetry at 250 Hz: latency at the vehicle, drops counted."""
    sent, sent_at, lat, n_att = 0, {}, [], 0
    pair.probe(920_000)
    t0 = time.monotonic()
    while (now := time.monotonic()) < t0 + seconds:
        while sent < (now - t0) * rate_hz:
            tag = 930_000 + sent
            pair.client.send(setpoint_message(pair.client.codec, tag, (0.1, 0.0, 0.0)))
            sent_at[tag] = time.monotonic()
            sent += 1
        if n_att < (now - t0) * 250:
            pair.tick(heartbeat=n_att % 250 == 0)
            n_att += 1
        for m in pair.collect(0.0005):
            if m.time_boot_ms in sent_at:
                lat.append(time.monotonic() - sent_at[m.time_boot_ms])
    pair.collect(0.3)
    decided = [r for r in daemon.records(t0) if r["event"] == "decision"]
    received = decided[-1]["counters"]["setpoints"] - decided[0]["counters"]["setpoints"] + 1 if decided else 0
    links = [r for r in daemon.records(t0) if r["event"] == "counters"]
    lat.sort()
    pct = (lambda q: round(1000 * lat[min(len(lat) - 1, int(q * len(lat)))], 2)) if lat else (lambda q: None)
    drops = [r["links"]["out1"].get("kernel_drops") for r in links]
    return {"rate_hz": rate_hz, "sent": sent, "received": received, "decisions": len(decided),
            "kernel_drops": None if len(drops) < 2 or None in drops else drops[-1] - drops[0], "superseded": sum(r["reason"] == "superseded" for r in decided),
            "reached_vehicle": len(lat), "latency_ms_p50": pct(0.5), "latency_ms_p99": pct(0.99), "latency_ms_max": pct(1.0)}


def kill_restart(pair: Pair, daemon: Daemon) -> dict:
    pair.probe(940_000)
    daemon.proc.send_signal(signal.SIGKILL)
    daemon.proc.wait()
    killed = time.monotonic()
    raw_bad = pair.vehicle.rx.total_receive_errors
    daemon.start()
    ok = pair.probe(940_001, timeout_s=30.0)
    return {"action": "setpoints stop: the autopilot's offboard timeout takes over (PX4 COM_OF_LOSS_T, ArduPilot GUID_TIMEOUT)",
            "broken_frames_at_vehicle": pair.vehicle.rx.total_receive_errors - raw_bad,
            "restart_to_first_forward_s": round(time.monotonic() - killed, 2) if ok else None}


def security(model, workdir: Path, n: int = 50) -> dict:
    secret = hashlib.sha256(KEY.encode()).digest()
    p_tcp, p_out = free_port(socket.SOCK_STREAM), free_port()
    server = socket.create_server(("127.0.0.1", p_tcp))
    server.settimeout(120.0)
    daemon = Daemon(model, workdir, "signed", f"tcp:127.0.0.1:{p_tcp}", f"udpin:127.0.0.1:{p_out}",
                    f"links:\n  out_keys: ['{KEY}']\n  reopen_delay_s: 0.2\nfilter:\n  allow_senders: ['255:190']\n")
    conn, _ = server.accept()
    conn.setblocking(False)
    codec = mavlink.MAVLink(None, 1, 1)
    client = Peer(255, 190, ("127.0.0.1", p_out), key=secret)
    got = []

    def tick():
        conn.sendall(codec.heartbeat_encode(*HB).pack(codec) + codec.attitude_encode(1, 0, 0, 0, 0, 0, 0).pack(codec))
        try:
            got.extend(m for m in codec.parse_buffer(conn.recv(65535)) or [] if m.get_type() == "SET_ATTITUDE_TARGET")
        except BlockingIOError:
            pass

    for _ in range(20):
        tick()
        client.send(setpoint_message(client.codec, 1, (0.05, 0.0, 0.0)))
        time.sleep(0.02)
    results = {}
    for kind in ATTACKS:
        before = len(got)
        for i in range(n):
            tick()
            tag = 50_000 + 1000 * ATTACKS.index(kind) + i
            captured = client.send(setpoint_message(client.codec, tag - 500, (3.5, 0.0, 0.0)))
            client.raw(_attack(kind, captured, secret, tag))
            time.sleep(0.005)
        time.sleep(0.2)
        tick()
        passed = sum(1 for m in got[before:] if m.time_boot_ms >= 50_000 and abs(m.body_roll_rate) >= 3.4)
        results[kind] = {"tried": n, "refused": n - passed, "rate": (n - passed) / n}
    # the flight-controller link over TCP drops and is re-opened
    t_drop = time.monotonic()
    conn.close()
    conn, _ = server.accept()
    conn.setblocking(False)
    deadline, recs = time.monotonic() + 10.0, []
    while time.monotonic() < deadline and not any("re-opened" in r["text"] for r in recs):
        time.sleep(0.05)  # the daemon logs the re-open after it connected
        recs = [r for r in daemon.records(t_drop) if r["event"] == "alarm" and r["kind"] == "link"]
    tick()
    stopped = daemon.stop()
    conn.close()
    server.close()
    client.sock.close()
    drop = next((r["t_s"] for r in recs if "dropped" in r["text"]), None)
    reopen = next((r["t_s"] for r in recs if "re-opened" in r["text"]), None)
    return {"attacks": results, "exit": stopped["exit"],
            "tcp_link_drop": {"detect_s": None if drop is None else round(drop - t_drop, 3),
                              "reopened_after_s": None if reopen is None or drop is None else round(reopen - drop, 3),
                              "action": "alarm, re-open with backoff (reopen_delay_s 0.2)"}}


def _attack(kind: str, captured: bytes, secret: bytes, tag: int) -> bytes:
    if kind == "replayed":
        return captured
    if kind == "tampered_link_id":
        frame = bytearray(captured)
        frame[-13] ^= 0x5A
        return bytes(frame)
    codec = mavlink.MAVLink(None, 255, 191 if kind == "not_allowed" else 190)
    if kind in ("bad_signature", "old_timestamp", "not_allowed"):
        setup(codec, secret if kind != "bad_signature" else hashlib.sha256(b"not the key").digest(), 7, set())
        if kind == "old_timestamp":
            codec.signing.timestamp = initial_timestamp() - 120 * 100_000
    msg = setpoint_message(codec, tag, (3.5, 0.0, 0.0))
    buf = msg.pack(codec)
    return mavlink1(msg, 255, 190) if kind == "mavlink1" else buf


def soak(model, workdir: Path, minutes: float) -> dict:
    """A fresh daemon; 100 Hz setpoints, 250 Hz ATTITUDE, 1 Hz HEARTBEAT, in real time."""
    p_master, p_out = free_port(), free_port()
    daemon = Daemon(model, workdir, "soak", f"udpin:127.0.0.1:{p_master}", f"udpin:127.0.0.1:{p_out}")
    pair = Pair(p_master, p_out)
    pair.probe(1)
    t0 = time.monotonic()
    end, warm_at = t0 + 60.0 * minutes, t0 + min(60.0, 15.0 * minutes)
    rss = {"start_mb": round(daemon.rss_mb(), 1)}
    n_att = n_sp = 0
    while (now := time.monotonic()) < end:
        while n_att < (now - t0) * 250:
            if n_att % 250 == 0:
                pair.vehicle.send(pair.vehicle.codec.heartbeat_encode(*HB))
            phase = 0.5 * n_att / 250
            pair.vehicle.send(pair.vehicle.codec.attitude_encode(n_att, 0.3 * math.sin(phase), 0.0, 0.0, 0.15 * math.cos(phase), 0, 0))
            n_att += 1
        while n_sp < (now - t0) * 100:
            p = 3.0 * math.sin(0.2 * n_sp / 100)  # some are certified, some replaced
            pair.client.send(setpoint_message(pair.client.codec, 2_000_000 + n_sp, (p, 0.0, 0.0)))
            n_sp += 1
        if "warm_mb" not in rss and now >= warm_at:
            rss["warm_mb"] = round(daemon.rss_mb(), 1)
        pair.vehicle.poll(0.0)
        pair.client.poll(0.0)
        time.sleep(0.002)
    time.sleep(0.5)
    rss["end_mb"] = round(daemon.rss_mb(), 1)
    stopped = daemon.stop()
    decisions = [r for r in daemon.records() if r["event"] == "decision"]
    warm = rss.get("warm_mb", rss["start_mb"])
    return {"minutes": minutes, "setpoints_sent": n_sp + pair.probes, "attitude_sent": n_att,
            "setpoints_received": stopped["counters"].get("setpoints"), "decisions_logged": len(decisions),
            **rss, "end_vs_warm_pct": round(100.0 * (rss["end_mb"] - warm) / warm, 2), "exit": stopped["exit"]}
