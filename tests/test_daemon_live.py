"""The daemon live, over real UDP on loopback: mavguard-sim <-> mavguard run <-> an offboard client.

One real-time flight (about 30 s) serves every test here: the client (which is also the ground
station) arms the vehicle, streams calm setpoints, sends an unsafe and a safe one, NaN ones,
keeps streaming through a gyro fault and an ATTITUDE dropout the scenario injects, then sends
1,000 Table-1-style requests (body rates uniform in the model's +-4 rad/s at whatever attitude
the vehicle has, in there-and-back pairs). Every setpoint carries a unique ``time_boot_ms`` tag, so each one the
vehicle received (the simulator's ground truth) is matched to its request.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from daemon_peers import fly_live, mavlink, stop, wait_for

from mavguard.kinematics import body_to_euler_rates

DATA = Path(__file__).parent / "data" / "daemon"
pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.realtime]

TABLE1_N = 1000
UNSAFE_TAG, SAFE_TAG, NAN_TAG0, TABLE1_TAG0 = 50_000, 50_001, 60_000, 100_000
UNSAFE_RATES, SAFE_RATES = (3.8, 0.0, 0.3), (0.2, -0.1, 0.05)
FAULT_START_S, DROPOUT_S = 9.0, (13.0, 14.0)

CONFIG = """\
detector:
  calibration_inputs: 250
alarms:
  min_interval_s: 0.3
"""


def _setpoint(peer, tag, rates, thrust=0.5, mask=128):
    return peer.send(peer.codec.set_attitude_target_encode(tag, 1, 1, mask, [1.0, 0.0, 0.0, 0.0], *rates, thrust))


@pytest.fixture(scope="module")
def flight(quadrotor_model_file, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live")
    truth, log, cfg = tmp / "truth.jsonl", tmp / "decisions.jsonl", tmp / "daemon.yaml"
    cfg.write_text(CONFIG)
    guard, sim, client = fly_live(["--model", str(quadrotor_model_file), "--config", str(cfg), "--log", str(log)],
                                  DATA / "live_flight.yaml", ["--truth", str(truth)])
    hb = lambda: client.send(client.codec.heartbeat_encode(18, 8, 0, 0, 4))  # noqa: E731
    texts, sent, sim_t, vehicle = [], {}, [0.0, time.monotonic()], {"armed": False, "mode": 0}
    rng = np.random.default_rng(2024)
    # uniform in the box, in there-and-back pairs (r, -r) so that the vehicle, which flies what
    # mavguard lets through, does not drift off to the edge of the box over the 1,000 requests
    half = rng.uniform(-4.0, 4.0, size=(TABLE1_N // 2, 3))
    table1 = np.stack([half, -half], axis=1).reshape(-1, 3)

    def pump(timeout=0.0):
        for msg in client.poll(timeout):
            kind = msg.get_type()
            if kind == "ATTITUDE":
                sim_t[:] = [msg.time_boot_ms / 1000.0, time.monotonic()]
            elif kind == "HEARTBEAT" and (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1):
                vehicle.update(armed=bool(msg.base_mode & 128), mode=(msg.custom_mode >> 16) & 0xFF)
            elif kind == "STATUSTEXT":  # with the vehicle's time then: its latest ATTITUDE here
                texts.append((sim_t[0], msg.severity, msg.text, msg.get_srcSystem(), msg.get_srcComponent()))

    def now_sim():  # the simulator's clock, carried on by the wall clock through a dropout
        return sim_t[0] + (time.monotonic() - sim_t[1])

    try:
        wait_for(client, lambda m: m.get_type() == "ATTITUDE", 30.0, keepalive=hb)
        tag, next_hb, next_cmd, specials, k1 = 1, 0.0, time.monotonic() + 0.3, 0, 0
        while True:
            pump(0.0)
            t = now_sim()
            if time.monotonic() >= next_hb:
                hb()
                next_hb = time.monotonic() + 0.5
            if time.monotonic() >= next_cmd:  # arm, then OFFBOARD once setpoints stream (PX4 refuses it before)
                next_cmd = time.monotonic() + 0.3
                if not vehicle["armed"]:
                    client.send(client.codec.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
                elif vehicle["mode"] != 6:
                    client.send(client.codec.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
            if 7.0 <= t and specials == 0:
                sent[UNSAFE_TAG] = (UNSAFE_RATES, _setpoint(client, UNSAFE_TAG, UNSAFE_RATES), t)
                sent[SAFE_TAG] = (SAFE_RATES, _setpoint(client, SAFE_TAG, SAFE_RATES), t)
                specials = 1
            elif 7.5 <= t and specials == 1:
                for i in range(5):
                    rates = (math.nan, 0.0, 0.0) if i % 2 == 0 else (0.1, math.inf, 0.0)
                    sent[NAN_TAG0 + i] = (rates, _setpoint(client, NAN_TAG0 + i, rates), t)
                specials = 2
            if t >= 16.0:
                if k1 >= TABLE1_N:
                    break
                rates = tuple(float(v) for v in table1[k1])
                sent[TABLE1_TAG0 + k1] = (rates, _setpoint(client, TABLE1_TAG0 + k1, rates), t)
                k1 += 1
                time.sleep(0.008)
                continue
            rates = (0.15 * math.sin(2 * math.pi * t / 4), 0.1 * math.cos(2 * math.pi * t / 4), 0.0)
            sent[tag] = (rates, _setpoint(client, tag, rates), t)
            tag += 1
            time.sleep(0.018)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            pump(0.05)
        code, err = stop(guard)
    finally:
        if guard.poll() is None:
            stop(guard)
        stop(sim)
        client.close()
    records = [json.loads(line) for line in truth.read_text().splitlines() if line.strip()]
    decisions = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    return {"truth": records, "log": decisions, "texts": texts, "sent": sent, "table1": table1,
            "stop": (code, err)}


def _received(flight):
    """Setpoints the vehicle received over the link, by tag."""
    out = {}
    for r in flight["truth"]:
        if r["kind"] == "setpoint" and r["source"] == "link":
            out.setdefault(int(round(r["sender_time_s"] * 1000)), r)
    return out


def _state_at(states, t_s):
    i = np.searchsorted([s["t_s"] for s in states], t_s, side="right") - 1
    return states[max(i, 0)]


def _true_input(state, rec):
    tr = state["true"]
    rates = [0.0 if rec["type_mask"] & bit else rec[k] for bit, k in ((1, "p_rad_s"), (2, "q_rad_s"), (4, "r_rad_s"))]
    euler = body_to_euler_rates(tr["roll_rad"], tr["pitch_rad"], *rates)
    return np.array([tr["roll_rad"], tr["pitch_rad"], tr["yaw_rad"], *euler], float)


def test_the_vehicle_flew_the_setpoints_mavguard_let_through(flight):
    states = [r for r in flight["truth"] if r["kind"] == "state"]
    offboard = [s for s in states if s["control"] == "offboard" and s["armed"]]
    assert offboard and offboard[0]["t_s"] < 7.0  # flying offboard before the first special setpoint
    rolls = np.array([s["true"]["roll_rad"] for s in offboard])
    assert np.ptp(rolls) > 0.05  # it moved
    in_control = [r for r in flight["truth"] if r["kind"] == "setpoint" and r.get("in_control")]
    assert len(in_control) > TABLE1_N


def test_no_setpoint_that_reached_the_vehicle_is_invalid(flight, quadrotor_problem):
    states = [r for r in flight["truth"] if r["kind"] == "state"]
    received = _received(flight)
    assert len(received) > TABLE1_N
    inputs = np.array([_true_input(_state_at(states, r["t_s"]), r) for r in received.values()])
    in_box = quadrotor_problem.box.contains(inputs)
    valid = quadrotor_problem.true_valid(inputs)
    bad = [tag for tag, ok, inside in zip(received, valid, in_box) if inside and not ok]
    margins = quadrotor_problem.true_margin(inputs)
    print(f"{len(received)} setpoints reached the vehicle; invalid under the truth: {len(bad)}",
          [(tag, received[tag]["sysid"], round(float(m), 4)) for tag, m, ok, inside in zip(received, margins, valid, in_box)
           if inside and not ok])
    assert bad == []
    # the rates of what arrived never leave the trained box either (zero-rate fallbacks included)
    assert np.all(np.abs(inputs[in_box][:, 3:]) <= 4.0)


def test_unsafe_setpoint_never_reaches_the_vehicle_and_a_safe_one_arrives_unchanged(flight, quadrotor_problem):
    received = _received(flight)
    unsafe, safe = received[UNSAFE_TAG], received[SAFE_TAG]
    assert (unsafe["sysid"], unsafe["compid"]) == (1, 191)  # sent by mavguard, not forwarded
    assert abs(unsafe["p_rad_s"]) < 2.5 and (unsafe["target_system"], unsafe["target_component"]) == (1, 1)
    assert (safe["sysid"], safe["compid"]) == (255, 190)
    sent_fields = mavlink.MAVLink(None).parse_buffer(flight["sent"][SAFE_TAG][1])[0].to_dict()
    for name, value in safe["fields"].items():
        assert value == sent_fields[name], name


def test_table1_requests_safe_ones_pass_unchanged_unsafe_ones_are_changed(flight, quadrotor_problem):
    states = [r for r in flight["truth"] if r["kind"] == "state"]
    received = _received(flight)
    changes, safe_flags, inside = [], [], []
    for k, req in enumerate(flight["table1"]):
        rec = received.get(TABLE1_TAG0 + k)
        if rec is None:
            continue
        st = _state_at(states, rec["t_s"])
        tr = st["true"]
        a_req = np.r_[tr["roll_rad"], tr["pitch_rad"], tr["yaw_rad"], body_to_euler_rates(tr["roll_rad"], tr["pitch_rad"], *req)]
        safe_flags.append(bool(quadrotor_problem.true_valid(a_req[None])[0]))
        inside.append(quadrotor_problem.box.contains_row(a_req))  # body rates of +-4 leave the box's Euler rates
        changes.append(float(np.linalg.norm(np.array([rec["p_rad_s"], rec["q_rad_s"], rec["r_rad_s"]]) - req)))
        if (rec["sysid"], rec["compid"]) == (255, 190):
            assert changes[-1] < 1e-5  # forwarded means unchanged (float32 on the wire)
    changes, safe_flags, inside = np.array(changes), np.array(safe_flags), np.array(inside)
    boxed = safe_flags & inside  # the Table 1 population: the model's box, where it can vouch for a request at all
    print(f"table-1: {len(changes)} of {TABLE1_N} received, {safe_flags.sum()} safe; median change to a safe request "
          f"{np.median(changes[safe_flags]):.4f} rad/s, share unchanged {np.mean(changes[safe_flags] < 1e-5):.3f}; "
          f"of the {boxed.sum()} safe inside the model's box {np.mean(changes[boxed] < 1e-5):.3f}; "
          f"median change to an unsafe one {np.median(changes[~safe_flags]):.3f} rad/s")
    assert len(changes) >= 0.98 * TABLE1_N
    assert np.median(changes[safe_flags]) < 1e-5
    assert np.all(changes[~safe_flags] > 1e-3)


def test_nan_setpoints_are_never_forwarded_the_fallback_goes_out_with_an_alarm(flight):
    received = _received(flight)
    for i in range(5):
        rec = received[NAN_TAG0 + i]
        assert (rec["sysid"], rec["compid"]) == (1, 191)
        assert rec["nonfinite"] == [] and [rec["p_rad_s"], rec["q_rad_s"], rec["r_rad_s"]] == [0.0, 0.0, 0.0]
    assert any("nonfinite" in text for _, _, text, _, _ in flight["texts"])
    reasons = [d["reason"] for d in flight["log"] if d["event"] == "decision" and d["action"] == "fallback"]
    assert reasons.count("nonfinite") == 5


def test_stale_telemetry_nothing_unchecked_is_forwarded(flight):
    lo, hi = DROPOUT_S
    during = [r for r in flight["truth"] if r["kind"] == "setpoint" and r["source"] == "link" and lo + 0.25 <= r["t_s"] < hi]
    assert len(during) > 10
    assert all((r["sysid"], r["compid"]) == (1, 191) and r["p_rad_s"] == 0.0 for r in during)
    assert any("stale" in text for _, _, text, _, _ in flight["texts"])
    assert any(d.get("reason") == "stale" for d in flight["log"] if d["event"] == "decision")


def test_sensor_fault_raises_critical_statustext_at_the_ground_station_within_half_a_second_of_flight(flight):
    """On the vehicle's clock: the fault's start in the simulator's ground truth against the
    ``time_boot_ms`` of the latest ATTITUDE the ground station had when the alarm arrived."""
    (fault,) = [r for r in flight["truth"] if r["kind"] == "fault" and r["phase"] == "start" and r["fault"] == "bias"]
    critical = [(t, text) for t, sev, text, sysid, comp in flight["texts"] if sev == 2 and "FAULT" in text]
    assert critical, f"no CRITICAL alarm; texts: {flight['texts'][:10]}"
    delay = critical[0][0] - fault["t_s"]
    print(f"fault at vehicle time {fault['t_s']} s; CRITICAL STATUSTEXT at the ground station {delay * 1000:.0f} ms "
          "of flight later")
    assert 0.0 <= delay <= 0.5, f"first CRITICAL: {critical[0]}; all texts: {flight['texts']}"
    assert all(sysid == 1 and comp == 191 for *_, sysid, comp in flight["texts"])


def test_daemon_stops_cleanly_on_sigterm(flight):
    code, err = flight["stop"]
    assert code == 0, err
    assert "stopped" in err
    assert flight["log"][-1]["event"] == "counters" and flight["log"][-1]["why"] == "stop"
