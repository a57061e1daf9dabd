"""Helpers for the daemon's integration tests: a MAVLink peer on a UDP socket, processes."""

from __future__ import annotations

import os
import select
import socket
import subprocess
import sys
import time

import mavguard  # noqa: F401  (MAVLink 2 before pymavlink is imported)
from pymavlink.dialects.v20 import ardupilotmega as mavlink

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class Peer:
    """A MAVLink endpoint on a UDP socket: sends to ``addr`` (or answers whoever talks to it)."""

    def __init__(self, system: int, component: int, addr=None, bind_port: int = 0, key: bytes | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", bind_port))
        self.sock.setblocking(False)
        self.addr = addr
        self.codec = mavlink.MAVLink(None, system, component)
        self.codec.robust_parsing = True
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        if key is not None:
            from mavguard.signing import setup

            setup(self.codec, key, 7, set())
            setup(self.rx, key, 8, set())

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def send(self, msg) -> bytes:
        buf = msg.pack(self.codec)
        self.codec.seq = (self.codec.seq + 1) % 256
        if self.addr is not None:
            self.sock.sendto(buf, self.addr)
        return buf

    def poll(self, timeout_s: float = 0.0) -> list:
        """Messages that arrived within ``timeout_s``."""
        out = []
        ready, _, _ = select.select([self.sock], [], [], timeout_s)
        while ready:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, ConnectionRefusedError):
                break
            if self.addr is None:
                self.addr = addr
            out.extend(self.rx.parse_buffer(data) or [])
        return out

    def close(self) -> None:
        self.sock.close()


def start(args: list[str], **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kw)


STOP_TIMEOUT_S = 30.0
"""How long a SIGTERM'd process may take before it is killed: long enough that only a hang (which
then shows as exit status -9) reaches it on a loaded machine."""


def stop(proc: subprocess.Popen, timeout_s: float = STOP_TIMEOUT_S) -> tuple[int, str]:
    """One SIGTERM, then wait (SIGKILL after ``timeout_s``); returns (exit status, stderr)."""
    if proc.poll() is not None:
        return proc.returncode, proc.stderr.read() if proc.stderr else ""
    proc.terminate()
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return proc.returncode, err


def wait_started(proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    """Wait for ``mavguard run``'s start-up line on stderr (its links are open, it is serving);
    ``timeout_s`` is there only to fail on a hang."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if select.select([proc.stderr], [], [], 0.2)[0]:
            line = proc.stderr.readline()
            if line.startswith("mavguard: filtering"):
                return
            if not line and proc.poll() is not None:
                break
    raise AssertionError(f"mavguard run did not start (exit status {proc.poll()})")


def wait_for(peer: Peer, predicate, timeout_s: float, keepalive=None) -> list:
    """Poll ``peer`` until a message satisfies ``predicate``; ``keepalive()`` every 0.2 s."""
    seen, deadline, next_ka = [], time.monotonic() + timeout_s, 0.0
    while time.monotonic() < deadline:
        if keepalive is not None and time.monotonic() >= next_ka:
            keepalive()
            next_ka = time.monotonic() + 0.2
        for msg in peer.poll(0.05):
            seen.append(msg)
            if predicate(msg):
                return seen
    raise AssertionError(f"timed out after {timeout_s} s; saw {sorted({m.get_type() for m in seen})}")


def fly_live(daemon_args: list[str], scenario, sim_args: list[str]) -> tuple[subprocess.Popen, subprocess.Popen, Peer]:
    """``mavguard run`` between a real-time sitl_mock flying ``scenario`` and an offboard client
    (sysid 255, compid 190) on loopback UDP; returns (daemon, simulator, client). The simulator
    starts once mavguard serves: the scenario's times are on the simulator's clock, however long
    mavguard took to load."""
    from conftest import free_udp_port

    p_sim, p_out = free_udp_port(), free_udp_port()
    guard = start(["-m", "mavguard.cli", "run", "--master", f"udpout:127.0.0.1:{p_sim}", "--out", f"udpin:127.0.0.1:{p_out}",
                   *daemon_args])
    try:
        wait_started(guard)
    except AssertionError:
        stop(guard)
        raise
    sim = start(["-m", "sitl_mock", "--connect", f"udpin:127.0.0.1:{p_sim}", "--scenario", str(scenario), *sim_args])
    return guard, sim, Peer(255, 190, ("127.0.0.1", p_out))
