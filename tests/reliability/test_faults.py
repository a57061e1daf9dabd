"""Faults against a live daemon, judged by the daemon's own log times: telemetry stops (the stale
policy within the configured age), the flight-controller link drops and comes back over UDP and
over TCP, a 10x setpoint flood (one decision per setpoint, a bounded queue), and the daemon killed
and restarted mid-flight over a real-time sitl_mock vehicle (whole frames only; the autopilot's own
offboard timeout takes over)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace

import pytest
from daemon_peers import ROOT, Peer, start, stop, wait_started

from conftest import free_tcp_port, free_udp_port
from mavguard.config import DaemonConfig
from mavguard.daemon import Daemon
from mavguard.monitor import Monitor, MonitorSettings

from .rig import ARMED, OFFBOARD, PX4, QUAD, Rig, assert_only_checked_setpoints_reached_the_vehicle, mavlink, setpoint

pytestmark = [pytest.mark.integration, pytest.mark.realtime]


def _config(**links):
    cfg = DaemonConfig()
    return replace(cfg, filter=replace(cfg.filter, max_attitude_age_s=0.1),
                   links=replace(cfg.links, **links), alarms=replace(cfg.alarms, min_interval_s=0.0))


def _pump_for(rig, seconds: float, telemetry: bool, tag0: int) -> None:
    end, k = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        if telemetry:
            rig.telemetry()
        rig.send(setpoint(rig.client.codec, tag0 + k, (0.1, 0.0, 0.0)))
        rig.pump()
        k += 1
        time.sleep(0.01)


def test_telemetry_stops_the_stale_policy_applies_within_the_configured_age(quadrotor_model, tmp_path):
    rig = Rig(quadrotor_model, tmp_path, _config())
    try:
        _pump_for(rig, 0.3, telemetry=True, tag0=1000)
        last_attitude_s = rig.monitor.state.t_s
        _pump_for(rig, 0.4, telemetry=False, tag0=2000)
        decisions = [d for d in rig.decisions() if d["t_s"] > last_attitude_s]
        alarms = [r for r in rig.records() if r["event"] == "alarm" and r["kind"] == "stale"]
    finally:
        rig.close()
    stale = [d for d in decisions if d["reason"] == "stale"]
    assert stale and all(d["action"] == "fallback" for d in stale)
    first = stale[0]["t_s"] - last_attitude_s
    fresh = [d for d in decisions if d["t_s"] - last_attitude_s <= 0.1]
    assert all(d["reason"] != "stale" for d in fresh)  # not before the configured age
    assert all(d["reason"] == "stale" for d in decisions if d["t_s"] - last_attitude_s > 0.1)
    (alarm,) = alarms
    print(f"telemetry stopped: first stale decision {first * 1000:.0f} ms after the last ATTITUDE "
          f"(age 100 ms), alarm after {(alarm['t_s'] - last_attitude_s) * 1000:.0f} ms")
    assert alarm["t_s"] - last_attitude_s > 0.1
    assert_only_checked_setpoints_reached_the_vehicle(rig)


def test_the_udp_flight_controller_link_drops_and_comes_back(quadrotor_model, tmp_path):
    rig = Rig(quadrotor_model, tmp_path, _config(vehicle_timeout_s=0.3))
    try:
        _pump_for(rig, 0.2, telemetry=True, tag0=1000)
        port = rig.vehicle.port
        rig.vehicle.close()  # the flight controller goes away (its port refuses)
        t_gone = rig.last_heartbeat_s  # the daemon's clock (time.monotonic) before the last HEARTBEAT
        _pump_for(rig, 0.5, telemetry=False, tag0=2000)
        rig.vehicle = Peer(1, 1, bind_port=port)  # and comes back on its port
        t_back = time.monotonic()
        _pump_for(rig, 0.3, telemetry=True, tag0=3000)
        links = [r for r in rig.records() if r["event"] == "alarm" and r["kind"] == "link"]
        after = [d for d in rig.decisions() if d["t_s"] > t_back + 0.05]
    finally:
        rig.close()
    assert [a["text"] for a in links] == ["MG vehicle link lost", "MG vehicle link back"]
    lost_s, back_s = links[0]["t_s"] - t_gone, links[1]["t_s"] - t_back
    print(f"UDP link: lost detected after {lost_s:.3f} s (timeout 0.3 s), back after {back_s:.3f} s")
    assert 0.3 <= lost_s and back_s >= 0.0  # lost no sooner than the configured timeout
    assert after and all(d["action"] == "forward" for d in after)


def test_the_tcp_flight_controller_link_drops_and_is_reopened(quadrotor_model, tmp_path):
    port, p_out = free_tcp_port(), free_udp_port()
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", port))
    server.listen(2)
    server.settimeout(10.0)
    cfg = _config(reopen_delay_s=0.2, reopen_max_s=0.5)
    log = tmp_path / "log.jsonl"
    daemon = Daemon(Monitor(quadrotor_model, MonitorSettings.of(cfg)), cfg, f"tcp:127.0.0.1:{port}",
                    [f"udpin:127.0.0.1:{p_out}"], decision_log=log)
    client = Peer(255, 190, ("127.0.0.1", p_out))
    codec = mavlink.MAVLink(None, 1, 1)
    daemon.open()

    def fly(conn, seconds, tag0):
        end, k = time.monotonic() + seconds, 0
        while time.monotonic() < end:
            conn.sendall(codec.heartbeat_encode(QUAD, PX4, ARMED, OFFBOARD, 4).pack(codec)
                         + codec.attitude_encode(k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(codec))
            daemon.step(0.0)
            client.send(setpoint(client.codec, tag0 + k, (0.1, 0.0, 0.0)))
            daemon.step(0.0)
            daemon.step(0.0)
            k += 1
            time.sleep(0.01)

    try:
        first, _ = server.accept()
        client.send(client.codec.heartbeat_encode(18, 8, 0, 0, 4))
        fly(first, 0.2, 1000)
        first.close()
        t_drop = time.monotonic()
        second = None
        while second is None and time.monotonic() - t_drop < 5.0:
            daemon.step(0.01)
            server.settimeout(0.01)
            try:
                second, _ = server.accept()
            except socket.timeout:
                pass
        t_back = time.monotonic()
        fly(second, 0.2, 2000)
        second.close()
    finally:
        daemon.shutdown(timeout_s=0.0)
        client.close()
        server.close()
        import gc

        gc.unfreeze()
    records = [json.loads(line) for line in log.read_text().splitlines()]
    texts = [(r["t_s"], r["text"]) for r in records if r["event"] == "alarm" and r["kind"] == "link"]
    kinds = [t for _, t in texts]
    assert kinds[:2] == ["MG master link dropped", "MG master link re-opened"]
    dropped_s, reopened_s = texts[0][0] - t_drop, texts[1][0] - texts[0][0]
    print(f"TCP link: drop detected after {dropped_s * 1000:.0f} ms, re-opened {reopened_s:.3f} s later (delay 0.2 s)")
    assert reopened_s >= 0.2
    after = [r for r in records if r["event"] == "decision" and r["t_s"] > t_back + 0.05]
    assert after and all(r["action"] == "forward" for r in after)


def test_a_10x_setpoint_flood_queues_one_per_sender_and_every_setpoint_has_one_decision(quadrotor_model, tmp_path):
    rig = Rig(quadrotor_model, tmp_path)
    try:
        turns, burst = 50, 12
        n0 = len(rig.decisions())
        for t in range(turns):
            rig.telemetry()
            for b in range(burst):
                rig.send(setpoint(rig.client.codec, 100 * t + b, (0.1, 0.0, 0.0)))
            rig.pump(1)
        rig.pump()
        decisions = rig.decisions()[n0:]
        got = [m.time_boot_ms for m in rig.setpoints_at_vehicle()]
        c = rig.monitor.counters
    finally:
        rig.close()
    queue = DaemonConfig().links.setpoint_queue
    assert burst > queue
    assert len(decisions) == turns * burst  # one decision per setpoint received
    assert c["superseded"] == turns * (burst - queue)
    assert sum(d["reason"] == "superseded" for d in decisions) == turns * (burst - queue)
    assert len(got) == turns * queue and all(tag % 100 >= burst - queue for tag in got)  # the newest of each burst
    print(f"flood: {turns * burst} setpoints, {c['superseded']} superseded (counted), {len(got)} decided and sent")


SIM_SCENARIO = """\
name: kill_restart
seed: 7
vehicle: {autopilot: px4, rate_time_constant_s: [0.05, 0.05, 0.1], offboard_timeout_s: 0.5}
telemetry: {attitude_rate_hz: 100}
offboard: {arm_s: 0.5, mode_s: 2.0, mode: OFFBOARD, segments: []}
"""


@pytest.mark.slow
def test_the_daemon_killed_mid_flight_sends_no_half_setpoint_and_the_offboard_timeout_takes_over(
        quadrotor_model_file, tmp_path):
    p_master, p_out = free_udp_port(), free_udp_port()
    scenario, truth = tmp_path / "s.yaml", tmp_path / "truth.jsonl"
    scenario.write_text(SIM_SCENARIO)
    args = ["-m", "mavguard.cli", "run", "--master", f"udpin:127.0.0.1:{p_master}", "--out", f"udpin:127.0.0.1:{p_out}",
            "--model", str(quadrotor_model_file)]
    first = start(args + ["--log", str(tmp_path / "a.jsonl")])
    second = sim = None
    client = Peer(255, 190, ("127.0.0.1", p_out))
    try:
        wait_started(first)
        sim = subprocess.Popen([sys.executable, "-m", "sitl_mock", "--connect", f"udpout:127.0.0.1:{p_master}",
                                "--scenario", str(scenario), "--truth", str(truth), "--duration", "120"],
                               cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

        def stream(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                client.send(setpoint(client.codec, 0, (0.2, 0.0, 0.0)))
                client.poll(0.02)

        stream(6.0)  # armed at 0.5 s, OFFBOARD at 2 s of the simulator's clock
        first.send_signal(signal.SIGKILL)
        first.communicate()
        stream(1.5)  # nobody forwards them
        second = start(args + ["--log", str(tmp_path / "b.jsonl")])
        wait_started(second)
        stream(2.0)
        code, _ = stop(second)
        second = None
        sim.send_signal(signal.SIGTERM)
        sim.communicate(timeout=30)
    finally:
        for proc in (first, second, sim):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.communicate()
        client.close()
    records = [json.loads(line) for line in truth.read_text().splitlines()]
    end = records[-1]
    assert end["kind"] == "end" and end["counts"]["bad_packets"] == 0  # the vehicle never saw a broken frame
    controls = [(r["control"], r["t_s"]) for r in records if r["kind"] == "control"]
    names = [c for c, _ in controls]
    assert names[:3] == ["stabilized", "offboard", "offboard_timeout"], names
    setpoints = [r["t_s"] for r in records if r["kind"] == "setpoint" and r["source"] == "link"]
    last_before = max(t for t in setpoints if t < controls[2][1])
    taken_s = controls[2][1] - last_before
    print(f"killed: the vehicle's offboard timeout took over {taken_s:.3f} s after the last setpoint (0.5 s); "
          f"controls {names}")
    assert 0.5 <= taken_s <= 0.6
    decided = [json.loads(line) for line in (tmp_path / "b.jsonl").read_text().splitlines()]
    assert code == 0 and any(r["event"] == "decision" and r["action"] == "forward" for r in decided)  # serving again
