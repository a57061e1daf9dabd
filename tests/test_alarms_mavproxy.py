"""Alarms where operators look: the real MAVProxy (PyPI) on an ``--out`` link of ``mavguard run``
prints a CRITICAL fault alarm of a sitl_mock vehicle with an injected gyro fault, when alarms go
out as the autopilot's own component (``alarms.source: autopilot``).

Real time on loopback UDP. The peers start in turn, each once the one before is ready: MAVProxy
(listening), then mavguard (serving), then the simulator, so the fault's time on the simulator's
clock needs to leave room only for the checks' calibration, however slowly the others started. The
delay is judged by the simulator's clock: MAVProxy's own telemetry log holds every message it
received in order, and the last ATTITUDE before the alarm's STATUSTEXT carries the vehicle's
``time_boot_ms`` at that moment."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import pytest
from daemon_peers import start, stop, wait_started

from conftest import free_udp_port

DATA = Path(__file__).parent / "data" / "daemon"
FAULT_S = 15.0
pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.realtime]


def _mavproxy() -> str:
    import sys

    exe = Path(sys.executable).with_name("mavproxy.py")
    if not exe.exists() and shutil.which("mavproxy.py") is None:
        pytest.skip("MAVProxy is not installed (pip install MAVProxy)")
    return str(exe if exe.exists() else shutil.which("mavproxy.py"))


def test_mavproxy_shows_the_critical_alarm_as_the_autopilots_text(quadrotor_model_file, tmp_path):
    import subprocess
    import sys

    from pymavlink import mavutil

    mavproxy = _mavproxy()
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text("alarms:\n  source: autopilot\n")
    p_sim, p_gcs = free_udp_port(), free_udp_port()
    tlog = tmp_path / "mavproxy.tlog"
    gcs = subprocess.Popen([sys.executable, "-u", mavproxy, f"--master=udpin:127.0.0.1:{p_gcs}", "--non-interactive",
                            f"--logfile={tlog}", f"--state-basedir={tmp_path}"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, cwd=tmp_path)
    guard = sim = None
    console = []
    try:
        import os
        import selectors

        os.set_blocking(gcs.stdout.fileno(), False)
        sel = selectors.DefaultSelector()
        sel.register(gcs.stdout, selectors.EVENT_READ)

        def read_console(until, deadline_s):
            deadline = time.monotonic() + deadline_s
            while time.monotonic() < deadline and not any(until in line for line in console):
                for _ in sel.select(0.5):
                    chunk = gcs.stdout.read()
                    if chunk:
                        console.extend(chunk.splitlines())
                assert gcs.poll() is None, "MAVProxy stopped:\n" + "\n".join(console[-30:])
                assert all(p is None or p.poll() is None for p in (sim, guard)), \
                    "the simulator or the daemon stopped:\n" + "\n".join(console[-30:])

        read_console("Waiting for heartbeat", 120.0)  # MAVProxy's link is open; the 120 s only fail a hang
        assert any("Waiting for heartbeat" in line for line in console), "MAVProxy did not open its link:\n" + "\n".join(console)
        guard = start(["-m", "mavguard.cli", "run", "--master", f"udpout:127.0.0.1:{p_sim}", "--out", f"udpout:127.0.0.1:{p_gcs}",
                       "--model", str(quadrotor_model_file), "--config", str(cfg), "--log", str(tmp_path / "decisions.jsonl")])
        wait_started(guard)
        sim = start(["-m", "sitl_mock", "--connect", f"udpin:127.0.0.1:{p_sim}", "--scenario", str(DATA / "mavproxy_fault.yaml")])
        read_console("MG FAULT", 120.0)
        # MAVProxy writes its tlog from a queue: wait (bounded) until the alarm is in it before stopping it
        logged = time.monotonic() + 30.0
        while time.monotonic() < logged and not (tlog.exists() and b"MG FAULT" in tlog.read_bytes()):
            time.sleep(0.2)
    finally:
        for proc in (guard, sim):
            if proc is not None:
                stop(proc)
        gcs.terminate()
        try:
            gcs.wait(10)
        except subprocess.TimeoutExpired:
            gcs.kill()
            gcs.wait(10)
        gcs.stdout.close()
    shown = [line for line in console if "MG FAULT" in line]
    assert shown, "MAVProxy's console shows no mavguard alarm:\n" + "\n".join(console[-30:])
    print(f"MAVProxy printed: {shown[0]!r}")
    assert shown[0].startswith("AP: MG FAULT") and "roll" in shown[0]

    # the simulator's time when MAVProxy got it: the vehicle's clock in the ATTITUDE just before
    log = mavutil.mavlink_connection(str(tlog))
    vehicle_t_s, alarm_t_s, last_seq, gaps = None, None, None, 0
    while (msg := log.recv_match()) is not None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (1, 1) or msg.get_type() == "BAD_DATA":
            continue
        if last_seq is not None and msg.get_seq() != (last_seq + 1) % 256:
            gaps += 1
        last_seq = msg.get_seq()
        if msg.get_type() == "ATTITUDE":
            vehicle_t_s = msg.time_boot_ms / 1000.0
        elif msg.get_type() == "STATUSTEXT" and "MG FAULT" in msg.text and alarm_t_s is None:
            alarm_t_s = vehicle_t_s  # from (1, 1): as the autopilot
    log.close()
    assert alarm_t_s is not None
    print(f"alarm on MAVProxy's link at vehicle time {alarm_t_s:.3f} s, {alarm_t_s - FAULT_S:.3f} s after the fault; "
          f"gaps or repeats in the vehicle's sequence: {gaps}")
    assert FAULT_S <= alarm_t_s <= FAULT_S + 0.5
    assert gaps == 0  # the alarm took a place in the vehicle's sequence: no gap, no repeat a GCS counts as loss
