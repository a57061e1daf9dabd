"""mavguard-sim over real sockets on loopback: a plain pymavlink client, MAVProxy, the CLI.

The simulator runs as a subprocess (``python -m sitl_mock``, which is ``mavguard-sim``). Ports
come from binding port 0. The only timing asserted is the ATTITUDE rate (±10 %, on the vehicle's
clock); the rate-loop and levelling checks use the simulator's own clock (``time_boot_ms`` and the
ground truth).
"""

import math
import os
import queue
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import sitl_mock  # noqa: F401  (MAVLINK20 before pymavlink)
from pymavlink import mavutil

from sitl_mock import (RealtimeServer, Scenario, Simulation, TruthWriter, open_link,
                       parse_connection, read_truth)
from sitl_mock.cli import main

#: Real-time vehicles, MAVProxy and pymavlink peers are `realtime`, each test marked; the lockstep
#: runs (virtual clock) and the command line are not (`pytest -m realtime` selects the marked ones).
realtime = pytest.mark.realtime

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "config" / "scenarios"


def sim_env():
    return {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
            "PYTHONUNBUFFERED": "1"}


def start_sim(*args):
    return subprocess.Popen([sys.executable, "-m", "sitl_mock", *map(str, args)], cwd=REPO,
                            env=sim_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)


def stop(proc, sig=signal.SIGTERM):
    """Signal the simulator, wait for it, return (exit code, stderr)."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        pytest.fail("the simulator did not stop on " + sig.name)
    return proc.returncode, err


def bound_port(proc, kind):
    """The port the simulator reports on its first stderr line (for port 0)."""
    line = proc.stderr.readline()
    found = re.search(rf"{kind}:127\.0\.0\.1:(\d+)", line)
    assert found, f"no {kind} port in {line!r}"
    return int(found.group(1))


def write_scenario(tmp_path, text):
    path = tmp_path / "scenario.yaml"
    path.write_text(text)
    return path


def recv(conn, timeout_s=0.01):
    return conn.recv_match(blocking=True, timeout=timeout_s)


def wait_for(conn, predicate, timeout_s=15.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = recv(conn, 0.1)
        if msg is not None and predicate(msg):
            return msg
    pytest.fail("timed out waiting for a message")


def drain(conn):
    while conn.recv_match(blocking=False) is not None:
        pass


# ---- the acceptance test: a plain pymavlink client over UDP --------------------------------

PX4_SCENARIO = """\
name: link_px4
seed: 5
vehicle: {autopilot: px4, rate_time_constant_s: [0.1, 0.1, 0.2], offboard_timeout_s: 0.5}
telemetry: {attitude_rate_hz: 100}
sensors: {gyro_noise_rad_s: 0.005, attitude_noise_rad: 0.002}
"""


@realtime
@pytest.mark.integration
@pytest.mark.slow
def test_pymavlink_client_arms_flies_rates_and_sees_the_timeout_level_it(tmp_path):
    client = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                        source_component=190)
    port = client.port.getsockname()[1]
    truth = tmp_path / "truth.jsonl"
    proc = start_sim("--connect", f"udpout:127.0.0.1:{port}", "--scenario",
                     write_scenario(tmp_path, PX4_SCENARIO), "--truth", truth, "--duration", 120)
    try:
        hb = client.wait_heartbeat(timeout=30)
        assert hb is not None, "no HEARTBEAT"
        assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type, hb.autopilot) == (
            1, 1, mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4)
        assert mavutil.mode_string_v10(hb) == "STABILIZED"

        # ATTITUDE at the configured 100 Hz on the vehicle's own clock (time_boot_ms): samples
        # per second of vehicle time between the first and the last, over about 3 s of arrivals
        drain(client)
        boot_ms, start = [], time.monotonic()
        while time.monotonic() - start < 3.0:
            msg = recv(client, 0.05)
            if msg is not None and msg.get_type() == "ATTITUDE":
                boot_ms.append(msg.time_boot_ms)
        assert len(boot_ms) > 100
        rate_hz = 1000.0 * (len(boot_ms) - 1) / (boot_ms[-1] - boot_ms[0])
        print(f"ATTITUDE at {rate_hz:.1f} Hz of vehicle time (configured 100)")
        assert 0.9 * 100 <= rate_hz <= 1.1 * 100

        client.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                     1, 0, 0, 0, 0, 0, 0)
        ack = wait_for(client, lambda m: m.get_type() == "COMMAND_ACK")
        assert (ack.command, ack.result) == (400, 0)

        # stream body rates (type_mask 128) at 50 Hz, switch to OFFBOARD, keep streaming 1.5 s
        command = (0.4, -0.3, 0.2)
        samples, acks = [], []
        sent, mode_requested, mode_accepted_at = 0, False, None
        start = time.monotonic()
        while mode_accepted_at is None or time.monotonic() - mode_accepted_at < 1.5:
            assert time.monotonic() - start < 20, "OFFBOARD was never accepted"
            if time.monotonic() - start >= sent / 50:
                client.mav.set_attitude_target_send(0, 1, 1, 128, [1, 0, 0, 0], *command, 0.5)
                sent += 1
            if sent >= 10 and not mode_requested:
                client.set_mode("OFFBOARD")  # pymavlink's PX4 path: DO_SET_MODE 1, 6, 0
                mode_requested = True
            msg = recv(client, 0.002)
            if msg is None:
                continue
            if msg.get_type() == "ATTITUDE":
                samples.append(msg)
            elif msg.get_type() == "COMMAND_ACK" and msg.command == 176:
                acks.append(msg.result)
                if msg.result == 0:
                    mode_accepted_at = time.monotonic()
        assert acks[-1] == 0
        # setpoints stop: keep listening for 3 s (timeout 0.5 s, then levelling)
        stopped = time.monotonic()
        while time.monotonic() - stopped < 3.0:
            msg = recv(client, 0.05)
            if msg is not None and msg.get_type() == "ATTITUDE":
                samples.append(msg)
        code, err = stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        client.close()
    assert code == 0 and "Traceback" not in err

    records = read_truth(truth)
    assert records[-1]["kind"] == "end" and records[-1]["reason"] == "signal"
    controls = [(r["control"], r["t_s"]) for r in records if r["kind"] == "control"]
    assert [c for c, _ in controls] == ["stabilized", "offboard", "offboard_timeout"]
    t_offboard, t_timeout = controls[1][1], controls[2][1]
    setpoints = [r for r in records if r["kind"] == "setpoint"]
    assert len(setpoints) == sent and all(r["sysid"] == 255 and r["compid"] == 190
                                          and r["type_mask"] == 128 for r in setpoints)
    assert t_timeout == pytest.approx(setpoints[-1]["t_s"] + 0.5 + 0.001, abs=1e-9)

    taus, sigma = (0.1, 0.1, 0.2), 0.005
    tracked = checked_1tau = 0
    for msg in samples:
        t = msg.time_boot_ms / 1000.0
        if not t_offboard <= t < t_timeout:
            continue
        for c, tau, meas in zip(command, taus, (msg.rollspeed, msg.pitchspeed, msg.yawspeed)):
            expected = c * -math.expm1(-(t - t_offboard) / tau)  # the first-order step response
            assert abs(meas - expected) <= 5 * sigma
            if t - t_offboard >= 3 * tau:  # converged: within 5 % of the command, plus noise
                assert abs(meas - c) <= 0.05 * abs(c) + 5 * sigma
                tracked += 1
            elif abs(t - t_offboard - tau) < 0.006:  # one time constant: 63 % of the way
                assert abs(meas - 0.632 * c) <= 0.05 * abs(c) + 5 * sigma
                checked_1tau += 1
    assert tracked >= 3 * 50 and checked_1tau >= 3
    level = [msg for msg in samples if msg.time_boot_ms / 1000.0 >= t_timeout + 1.5]
    assert len(level) >= 50
    assert all(abs(msg.roll) < 0.03 and abs(msg.pitch) < 0.03 for msg in level)
    tilt_at_timeout = max(abs(r["true"]["roll_rad"]) for r in records
                          if r["kind"] == "state" and r["t_s"] <= t_timeout)
    assert tilt_at_timeout > 0.3  # it really had something to level


# ---- ArduPilot flavour, udpin, SET_MODE, parameters, missions, a spoofer --------------------

ARDUPILOT_SCENARIO = """\
name: link_ardupilot
vehicle: {autopilot: ardupilot, sysid: 3, compid: 1}
faults:
  - {kind: spoof, sysid: 42, compid: 1, rate_hz: 10, values: {roll_rad: 0.3}, start_s: 0}
"""


@realtime
@pytest.mark.integration
def test_ardupilot_flavour_over_udpin(tmp_path):
    truth = tmp_path / "truth.jsonl"
    proc = start_sim("--connect", "udpin:127.0.0.1:0", "--truth", truth,
                     "--scenario", write_scenario(tmp_path, ARDUPILOT_SCENARIO))
    try:
        port = bound_port(proc, "udpin")
        client = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                            source_component=190)
        client.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                  0, 0, 0)  # the vehicle learns where to send
        hb = wait_for(client, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 3)
        assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert mavutil.mode_string_v10(hb) == "STABILIZE"
        spoofed = wait_for(client, lambda m: m.get_type() == "ATTITUDE" and m.get_srcSystem() == 42)
        assert spoofed.roll == pytest.approx(0.3)

        client.mav.set_mode_send(3, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        ack = wait_for(client, lambda m: m.get_type() == "COMMAND_ACK" and m.command == 11)
        assert ack.result == 0
        hb = wait_for(client, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 3
                      and m.custom_mode == 4)
        assert mavutil.mode_string_v10(hb) == "GUIDED" and not hb.base_mode & 128

        client.mav.param_request_list_send(3, 1)
        first = wait_for(client, lambda m: m.get_type() == "PARAM_VALUE")
        names = {first.param_id}
        while len(names) < first.param_count:
            names.add(wait_for(client, lambda m: m.get_type() == "PARAM_VALUE").param_id)
        assert {"SYSID_THISMAV", "GUID_TIMEOUT"} <= names
        client.mav.mission_request_list_send(3, 1)
        assert wait_for(client, lambda m: m.get_type() == "MISSION_COUNT").count == 0
        client.close()
        code, err = stop(proc, signal.SIGINT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert code == 0 and "Traceback" not in err and "KeyboardInterrupt" not in err
    records = read_truth(truth)
    assert [r["kind"] for r in records if r["kind"] in ("peer", "mode")] == ["peer", "mode"]
    assert any(r["kind"] == "fault" and r["fault"] == "spoof" for r in records)
    assert records[-1]["reason"] == "signal"


@realtime
@pytest.mark.integration
def test_tcpin_serves_one_client(tmp_path):
    proc = start_sim("--connect", "tcpin:127.0.0.1:0", "--duration", 60)
    try:
        port = bound_port(proc, "tcpin")
        client = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255)
        assert client.wait_heartbeat(timeout=15) is not None
        wait_for(client, lambda m: m.get_type() == "ATTITUDE")
        client.close()
        code, err = stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert code == 0 and "Traceback" not in err


@realtime
@pytest.mark.integration
def test_realtime_server_in_a_thread_stops_through_its_shutdown_seam(tmp_path):
    truth = TruthWriter(tmp_path / "truth.jsonl", wall_clock=time.time)
    link = open_link(parse_connection("udpin:127.0.0.1:0"))
    server = RealtimeServer(Simulation(Scenario(), record=truth, lockstep=False), link=link)
    thread = threading.Thread(target=server.run)
    thread.start()
    client = None
    try:
        port = int(link.describe().rsplit(":", 1)[1])
        client = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
        client.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert wait_for(client, lambda m: m.get_type() == "HEARTBEAT").get_srcSystem() == 1
    finally:
        server.shutdown()
        thread.join(timeout=10)
        link.close()
        truth.close()
        if client is not None:
            client.close()
    assert not thread.is_alive()
    records = read_truth(tmp_path / "truth.jsonl")
    assert records[-1]["kind"] == "end" and records[-1]["reason"] == "shutdown"
    assert all("wall_s" in r for r in records)


# ---- lockstep -----------------------------------------------------------------------------

def tlog_packets(path):
    """The packets of a .tlog (MAVLink 2 frames, each after an 8-byte timestamp)."""
    data, packets, i = Path(path).read_bytes(), [], 0
    while i < len(data):
        assert data[i + 8] == 0xFD
        length = 12 + data[i + 9] + (13 if data[i + 10] & 1 else 0)
        packets.append(data[i + 8:i + 8 + length])
        i += 8 + length
    return packets


@pytest.mark.integration
@pytest.mark.slow
def test_lockstep_runs_are_byte_identical_for_a_seed_and_differ_across_seeds(tmp_path):
    runs = {}
    for name, seed in (("a", 7), ("b", 7), ("c", 8)):
        runs[name] = start_sim("--lockstep", "--scenario", SCENARIOS / "all_faults.yaml", "--seed",
                               seed, "--record", tmp_path / f"{name}.tlog", "--truth",
                               tmp_path / f"{name}.jsonl", "-q")
    for proc in runs.values():
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
    a, b, c = ((tmp_path / f"{n}.tlog").read_bytes() for n in "abc")
    assert len(a) > 100_000 and a == b and a != c
    assert (tmp_path / "a.jsonl").read_bytes() == (tmp_path / "b.jsonl").read_bytes()
    # virtual-clock timestamps: the last packet is at the scenario's 30 s
    (t_us,) = struct.unpack(">Q", a[-len(tlog_packets(tmp_path / "a.tlog")[-1]) - 8:][:8])
    assert t_us == 30_000_000
    log = mavutil.mavlink_connection(str(tmp_path / "a.tlog"))
    types = set()
    while (msg := log.recv_match()) is not None:
        types.add(msg.get_type())
    log.close()
    assert {"HEARTBEAT", "ATTITUDE", "ATTITUDE_TARGET", "SYS_STATUS", "RC_CHANNELS"} <= types


@pytest.mark.integration
def test_lockstep_sends_on_its_link_exactly_what_it_records(tmp_path):
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)  # lockstep sends in a burst
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(0.2)
    got, finished = [], threading.Event()

    def drain_socket():  # until the simulator has exited and its last datagram is read
        while True:
            try:
                got.append(receiver.recv(65535))
            except socket.timeout:
                if finished.is_set():
                    return

    proc = start_sim("--lockstep", "--duration", 1, "--connect",
                     f"udpout:127.0.0.1:{receiver.getsockname()[1]}", "--record",
                     tmp_path / "run.tlog", "-q")
    reader = threading.Thread(target=drain_socket)
    reader.start()
    _, err = proc.communicate(timeout=60)
    finished.set()
    reader.join()
    receiver.close()
    assert proc.returncode == 0, err
    assert len(got) > 100 and got == tlog_packets(tmp_path / "run.tlog")


# ---- the command line ---------------------------------------------------------------------

@pytest.mark.parametrize("argv, code, message", [
    (["--connect", "serial:/dev/ttyUSB0:57600"], 2, "unknown kind 'serial'"),
    (["--connect", "udpout:127.0.0.1:0"], 2, r"port must be in \[1, 65535\], got 0"),
    (["--connect", "udpin:127.0.0.1:http"], 2, "port 'http' is not a number"),
    (["--lockstep"], 2, "--lockstep needs --duration"),
    ([], 2, "--connect CONN is required unless --lockstep"),
    (["--lockstep", "--duration", "1", "--truth", "/nonexistent/dir/t.jsonl"], 1,
     "cannot open /nonexistent/dir/t.jsonl"),
])
def test_cli_errors_are_one_line(argv, code, message, capsys):
    assert main(argv) == code
    err = capsys.readouterr().err
    assert re.search(message, err) and err.count("\n") == 1 and err.startswith("mavguard-sim: error:")


@pytest.mark.integration
def test_cli_bad_scenario_and_busy_port_in_a_real_process(tmp_path):
    bad = write_scenario(tmp_path, "telemetry:\n  attitude_rate_hz: 1000\n")
    proc = subprocess.run([sys.executable, "-m", "sitl_mock", "--lockstep", "--duration", "1",
                           "--scenario", str(bad)], cwd=REPO, env=sim_env(), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"mavguard-sim: error: {bad}: telemetry.attitude_rate_hz: must be a number in "
        "[50, 250], got 1000"]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        proc = subprocess.run([sys.executable, "-m", "sitl_mock", "--connect",
                               f"udpin:127.0.0.1:{busy.getsockname()[1]}"], cwd=REPO, env=sim_env(),
                              capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "Address already in use" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_cli_help_answers_the_questions(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for needle in ("--connect CONN", "udpout:HOST:PORT", "tcpin:HOST:PORT", "--lockstep",
                   "--truth FILE", "--record FILE.tlog", "--seed S", "--duration S", "exit status",
                   "SIGTERM"):
        assert needle in out


# ---- MAVProxy as the ground station --------------------------------------------------------

def mavproxy_path():
    here = Path(sys.executable).with_name("mavproxy.py")
    return str(here) if here.exists() else shutil.which("mavproxy.py")


@realtime
@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.skipif(mavproxy_path() is None, reason="mavproxy.py is not installed")
def test_mavproxy_connects_sees_the_heartbeat_arms_and_changes_mode(tmp_path):
    truth = tmp_path / "truth.jsonl"
    scenario = write_scenario(tmp_path, "vehicle: {autopilot: ardupilot}\n")
    sim = start_sim("--connect", "udpin:127.0.0.1:0", "--scenario", scenario, "--truth", truth)
    gcs = reader = None
    try:
        port = bound_port(sim, "udpin")
        gcs = subprocess.Popen([sys.executable, mavproxy_path(), f"--master=udpout:127.0.0.1:{port}"],
                               cwd=tmp_path, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
        lines: queue.Queue = queue.Queue()
        reader = threading.Thread(target=lambda: [lines.put(line) for line in gcs.stdout],
                                  daemon=True)
        reader.start()
        seen = []

        def expect(text, timeout_s=30.0):
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                try:
                    line = lines.get(timeout=0.2)
                except queue.Empty:
                    continue
                seen.append(line)
                if text in line:
                    return
            pytest.fail(f"MAVProxy never printed {text!r}; it printed:\n{''.join(seen)}")

        def command(text):
            gcs.stdin.write(text + "\n")
            gcs.stdin.flush()

        expect("Detected vehicle 1:1")
        expect("Mode STABILIZE")
        command("arm throttle")
        expect("COMPONENT_ARM_DISARM: ACCEPTED")
        expect("ARMED")
        command("mode ACRO")
        expect("Mode ACRO")
        command("disarm")
        expect("DISARMED")
        command("exit")
        gcs.stdin.close()
        try:
            gcs.wait(timeout=15)
        except subprocess.TimeoutExpired:  # its exit is MAVProxy's business, not the vehicle's
            gcs.terminate()
            gcs.wait(timeout=15)
        code, err = stop(sim)
    finally:
        if gcs is not None:
            if gcs.poll() is None:
                gcs.kill()
                gcs.wait()
            if reader is not None:
                reader.join(timeout=10)
            for pipe in (gcs.stdin, gcs.stdout):
                if not pipe.closed:
                    pipe.close()
        if sim.poll() is None:
            sim.kill()
            sim.communicate()
    assert code == 0, err
    records = read_truth(truth)
    assert [(r["armed"], r["sysid"]) for r in records if r["kind"] == "armed"] == [(True, 255),
                                                                                  (False, 255)]
    assert [r["mode"] for r in records if r["kind"] == "mode"] == ["ACRO"]
    assert any(r["kind"] == "peer" and r["sysid"] == 255 for r in records)
