"""The simulation on its virtual clock: schedules, message handling, the codec, every fault kind
in the measured stream and in the ground truth, and reproducibility. No sockets."""

import json
import math
import struct
from dataclasses import replace

import pytest

import sitl_mock  # noqa: F401  (MAVLINK20 before pymavlink)
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.generator.mavcrc import x25crc

from sitl_mock import messages as m
from sitl_mock.codec import Codec
from sitl_mock.scenario import scenario_from_dict
from sitl_mock.server import LockstepRunner
from sitl_mock.simulation import Simulation
from sitl_mock.tlog import TlogWriter
from sitl_mock.truth import TruthWriter, read_truth


def simulate(data, seconds, seed=None):
    """Run a scenario dict in-process; returns (simulation, truth records, outbound messages)."""
    records, outs = [], []
    sim = Simulation(scenario_from_dict(data), seed=seed, record=records.append)
    outs += sim.start()
    for _ in range(round(seconds * sim.physics_rate_hz)):
        outs += sim.step()
    return sim, records, outs


def client():
    return mavlink.MAVLink(None, srcSystem=255, srcComponent=190)


def kinds(records, kind):
    return [r for r in records if r["kind"] == kind]


def test_streams_run_at_their_configured_rates_exactly():
    _, records, outs = simulate({"telemetry": {"attitude_rate_hz": 150, "attitude_target_rate_hz": 20,
                                               "rc_channels_rate_hz": 5, "sys_status_rate_hz": 2}}, 10.0)
    count = {}
    for out in outs:
        count[type(out).__name__] = count.get(type(out).__name__, 0) + 1
    # samples at t = 0 and t = 10 s are both included
    assert count == {"Heartbeat": 11, "Attitude": 1501, "AttitudeTarget": 201, "RcChannels": 51,
                     "SysStatus": 21}
    assert len(kinds(records, "state")) == 1501
    times = [o.t_s for o in outs if isinstance(o, m.Attitude)]
    gaps = {round(b - a, 3) for a, b in zip(times, times[1:])}
    assert gaps == {0.006, 0.007}  # 1000 Hz ticks shared out evenly


def test_arming_mode_changes_and_acks_through_commands():
    sim, records, _ = simulate({}, 0.0)
    ack = sim.handle(m.CommandIn(255, 190, 1, 1, m.CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0)))
    assert ack == [m.CommandAck(0.0, 1, 1, 400, m.RESULT_ACCEPTED, 255, 190)]
    assert sim.vehicle.armed
    # ACRO via DO_SET_MODE as pymavlink's set_mode_px4 sends it, STABILIZED via SET_MODE
    ack = sim.handle(m.CommandIn(255, 190, 1, 0, m.CMD_DO_SET_MODE, (*mavutil.px4_map["ACRO"], 0, 0, 0, 0)))
    assert ack[0].result == m.RESULT_ACCEPTED and sim.vehicle.mode == "ACRO"
    ack = sim.handle(m.SetModeIn(255, 190, 1, 1, 7 << 16))
    assert ack[0].command == 11 and ack[0].result == m.RESULT_ACCEPTED
    assert sim.vehicle.mode == "STABILIZED"
    ack = sim.handle(m.CommandIn(255, 190, 1, 1, m.CMD_DO_SET_MODE, (1, 6, 0, 0, 0, 0, 0)))
    assert ack[0].result == m.RESULT_TEMPORARILY_REJECTED  # PX4: OFFBOARD needs a stream first
    assert sim.handle(m.CommandIn(255, 190, 1, 1, 12345, (0,) * 7))[0].result == m.RESULT_UNSUPPORTED
    assert sim.handle(m.CommandIn(255, 190, 7, 1, 400, (0,) * 7)) == []  # for another vehicle
    assert sim.vehicle.armed
    assert [(r["mode"], r["previous"]) for r in kinds(records, "mode")] == [
        ("ACRO", "STABILIZED"), ("STABILIZED", "ACRO")]
    assert [r["armed"] for r in kinds(records, "armed")] == [True]
    assert [r["result"] for r in kinds(records, "command")] == [0, 0, 0, 1, 3]


def test_parameters_missions_and_gcs_heartbeats():
    sim, records, _ = simulate({"vehicle": {"autopilot": "ardupilot", "offboard_timeout_s": 3}}, 0.0)
    values = sim.handle(m.ParamRequestIn(255, 190, 1))
    assert [v.index for v in values] == list(range(len(values))) and values[0].count == len(values)
    assert dict((v.name, v.value) for v in values)["GUID_TIMEOUT"] == 3.0
    assert [v.name for v in sim.handle(m.ParamRequestIn(255, 190, 1, "SYSID_THISMAV"))] == ["SYSID_THISMAV"]
    assert sim.handle(m.ParamRequestIn(255, 190, 1, "NO_SUCH")) == []
    assert sim.handle(m.MissionRequestIn(255, 190, 1, 0))[0] == m.MissionCount(0.0, 1, 1, 255, 190, 0)
    assert sim.handle(m.HeartbeatIn(255, 190, 6, 8)) == []
    sim.handle(m.HeartbeatIn(255, 190, 6, 8))
    assert len(kinds(records, "peer")) == 1


def test_codec_round_trip_and_setpoint_ground_truth(tmp_path):
    truth = TruthWriter(tmp_path / "t.jsonl")
    sim = Simulation(scenario_from_dict({}), record=truth)
    sim.start()
    codec = Codec()
    sender = client()
    buf = sender.set_attitude_target_encode(1234, 1, 1, 128 | 4, [1, 0, 0, 0], 0.5, math.nan, 0.25,
                                            0.6).pack(sender)
    buf += b"garbage!" + sender.set_attitude_target_encode(1250, 9, 1, 128, [1, 0, 0, 0], 0, 0,
                                                                  0, 0.5).pack(sender)
    msgs = codec.decode(buf, "peer")
    assert [type(x).__name__ for x in msgs] == ["SetpointIn", "SetpointIn"]
    assert codec.bad_packets >= 1
    for msg in msgs:
        sim.handle(msg)
    truth.close()
    setpoints = kinds(read_truth(tmp_path / "t.jsonl"), "setpoint")
    first, second = setpoints
    assert (first["sysid"], first["compid"], first["type_mask"]) == (255, 190, 132)
    assert first["accepted"] and not first["in_control"]  # disarmed, not in OFFBOARD
    assert first["q_rad_s"] is None and first["nonfinite"] == ["q_rad_s"]
    assert first["fields"]["time_boot_ms"] == 1234 and first["sender_time_s"] == 1.234
    assert first["p_rad_s"] == 0.5 and first["fields"]["body_roll_rate"] == 0.5
    assert not second["accepted"] and second["reason"] == "addressed to 9/1"
    # the file is strict JSON (no NaN tokens)
    for line in (tmp_path / "t.jsonl").read_text().splitlines():
        json.loads(line, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    # what the vehicle sends decodes with stock pymavlink as the vehicle's
    decoded = client().parse_buffer(codec.encode(m.Heartbeat(0.0, 1, 1, "px4", "OFFBOARD", True)))
    assert (decoded[0].get_srcSystem(), mavutil.mode_string_v10(decoded[0])) == (1, "OFFBOARD")


def test_thrust_body_extension_is_read_from_the_raw_payload():
    """This pymavlink dialect predates thrust_body; the codec reads it from the frame."""
    payload = struct.pack("<I4fffffBBB", 0, 1, 0, 0, 0, 0.1, 0.2, 0.3, 0.9, 1, 1, 128 | 32)
    payload += struct.pack("<3f", 0.0, 0.0, -0.35)
    header = struct.pack("<BBBBBBBHB", 253, len(payload), 0, 0, 0, 255, 190, 82, 0)
    crc = x25crc(header[1:] + payload)
    crc.accumulate(bytes([mavlink.MAVLink_set_attitude_target_message.crc_extra]))
    frame = header + payload + struct.pack("<H", crc.crc)
    (sp,) = Codec().decode(frame)
    assert sp.thrust_body == pytest.approx((0.0, 0.0, -0.35))
    sim = Simulation(scenario_from_dict({}))
    sim.handle(sp)
    sim.vehicle.arm(True)
    sim.vehicle.set_mode("OFFBOARD", 0.0)
    sim.step()
    assert sim.vehicle.thrust == pytest.approx(0.35)


# ---- faults -------------------------------------------------------------------------------

FAULTS = [
    {"kind": "noise", "sensor": "gyro", "axes": ["roll", "pitch", "yaw"], "factor": 4.0,
     "start_s": 1.0, "end_s": 2.0},
    {"kind": "bias", "sensor": "gyro", "axes": ["roll"], "value": [0.2, 0, 0], "start_s": 2.5,
     "end_s": 3.0},
    {"kind": "drift", "sensor": "attitude", "axes": ["pitch"], "rate": [0, 0.05, 0],
     "start_s": 3.5, "end_s": 4.0},
    {"kind": "stuck", "sensor": "gyro", "axes": ["yaw"], "start_s": 4.5, "end_s": 5.0},
    {"kind": "dropout", "start_s": 5.5, "end_s": 6.0},
    {"kind": "spoof", "sysid": 42, "compid": 1, "rate_hz": 20, "values": {"roll_rad": 0.3},
     "start_s": 6.5, "end_s": 7.0},
]
BASE = {"seed": 11, "telemetry": {"attitude_rate_hz": 50},
        "offboard": {"arm_s": 0.1, "mode_s": 0.2,
                     "segments": [{"start_s": 0.0, "end_s": 8.0, "p_rad_s": 0.05, "q_rad_s": -0.04,
                                   "r_rad_s": 0.3}]}}


def lockstep_tlog(tmp_path, name, data, seconds=7.5):
    records = []
    sim = Simulation(scenario_from_dict(data), record=records.append)
    tlog = TlogWriter(tmp_path / f"{name}.tlog")
    LockstepRunner(sim, tlog=tlog, duration_s=seconds).run()
    tlog.close()
    log = mavutil.mavlink_connection(str(tmp_path / f"{name}.tlog"))
    attitude, others = {}, []
    while (msg := log.recv_match()) is not None:
        if msg.get_type() == "ATTITUDE" and msg.get_srcSystem() == 1:
            attitude[msg.time_boot_ms] = (msg.roll, msg.pitch, msg.yaw, msg.rollspeed,
                                          msg.pitchspeed, msg.yawspeed)
        elif msg.get_srcSystem() != 1:
            others.append((msg.get_srcSystem(), msg.get_type(), msg.time_boot_ms
                           if msg.get_type() == "ATTITUDE" else round(log._timestamp * 1000)))
    log.close()
    return attitude, others, records


def changed_times_ms(faulty, nominal, field):
    return [t for t in sorted(nominal) if t in faulty and abs(faulty[t][field] - nominal[t][field]) > 1e-6]


def test_every_fault_kind_appears_on_schedule_in_the_stream_and_the_truth(tmp_path):
    nominal, spoof_free, _ = lockstep_tlog(tmp_path, "nominal", BASE)
    faulty, others, records = lockstep_tlog(tmp_path, "faulty", {**BASE, "faults": FAULTS})
    assert spoof_free == []
    true = {round(r["t_s"] * 1000): r["true"] for r in kinds(records, "state")}
    step_ms = 20

    def span(times):  # first and last affected sample, in ms
        return (times[0], times[-1]) if times else None

    # noise x4 on the gyro: the residual to the truth is exactly 4 times the nominal one
    noisy = changed_times_ms(faulty, nominal, 4)  # pitch rate: only the noise fault touches it
    assert span(noisy) == (1000, 2000 - step_ms)
    for t in noisy:
        for k, name in zip((3, 4, 5), ("p_rad_s", "q_rad_s", "r_rad_s")):
            assert faulty[t][k] - true[t][name] == pytest.approx(4 * (nominal[t][k] - true[t][name]),
                                                                 abs=1e-6)
    # bias +0.2 rad/s on roll rate only
    biased = [t for t in changed_times_ms(faulty, nominal, 3) if t not in noisy]
    assert span(biased) == (2500, 3000 - step_ms)
    assert all(faulty[t][3] - nominal[t][3] == pytest.approx(0.2, abs=1e-6) for t in biased)
    assert changed_times_ms(faulty, nominal, 5) == noisy + [t for t in sorted(faulty)
                                                          if 4500 <= t < 5000]  # noise, stuck
    # drift 0.05 rad/s on the pitch angle, from 0 at its start (so the first change is 1 sample in)
    drifting = changed_times_ms(faulty, nominal, 1)
    assert span(drifting) == (3500 + step_ms, 4000 - step_ms)
    assert all(faulty[t][1] - nominal[t][1] == pytest.approx(0.05 * (t - 3500) / 1000, abs=1e-6)
               for t in drifting)
    # stuck yaw rate: holds the last value reported before 4.5 s
    stuck = [t for t in sorted(faulty) if 4500 <= t < 5000]
    assert {faulty[t][5] for t in stuck} == {faulty[4500 - step_ms][5]}
    assert len({nominal[t][5] for t in stuck}) == len(stuck)
    assert faulty[5000][5] == nominal[5000][5]
    # dropout: no vehicle ATTITUDE in [5.5, 6.0), present on both sides
    missing = [t for t in sorted(nominal) if t not in faulty]
    assert span(missing) == (5500, 6000 - step_ms) and len(missing) == 25
    # spoof: ATTITUDE (20 Hz) and HEARTBEAT from sysid 42 in [6.5, 7.0) only
    spoofed = [t for sysid, kind, t in others if kind == "ATTITUDE"]
    assert {sysid for sysid, _, _ in others} == {42}
    assert spoofed == list(range(6500, 7000, 50))
    assert [kind for _, kind, _ in others].count("HEARTBEAT") == 1
    # the ground truth has each start and end at its scheduled time
    fault_records = kinds(records, "fault")
    assert [(r["fault"], r["phase"], r["t_s"]) for r in fault_records] == [
        (f["kind"], phase, f[f"{phase}_s"]) for f in FAULTS for phase in ("start", "end")]
    assert len(kinds(records, "spoof")) == len(others)
    states = {round(r["t_s"] * 1000): r for r in kinds(records, "state")}
    assert not states[5500]["sent"] and states[5500]["meas"] is None and states[6000]["sent"]


def test_faults_do_not_change_the_vehicle_only_what_it_reports(tmp_path):
    _, _, nominal = lockstep_tlog(tmp_path, "n", BASE, seconds=3.0)
    _, _, faulty = lockstep_tlog(tmp_path, "f", {**BASE, "faults": FAULTS}, seconds=3.0)
    assert [r["true"] for r in kinds(faulty, "state")] == [r["true"] for r in kinds(nominal, "state")]


def test_same_seed_same_stream_other_seed_differs():
    def attitude(seed):
        _, _, outs = simulate({**BASE, "faults": FAULTS}, 2.0, seed=seed)
        codec = Codec()
        return b"".join(codec.encode(o) for o in outs)

    assert attitude(3) == attitude(3)
    assert attitude(3) != attitude(4)


def test_scripted_offboard_flight_is_recorded_end_to_end():
    sim, records, _ = simulate({**BASE, "vehicle": {"offboard_timeout_s": 0.3}}, 10.0)
    assert [r["control"] for r in kinds(records, "control")] == [
        "stabilized", "offboard", "offboard_timeout"]
    timeout = kinds(records, "control")[-1]
    last_setpoint = kinds(records, "setpoint")[-1]
    assert timeout["t_s"] == pytest.approx(last_setpoint["t_s"] + 0.3 + 0.001)
    assert all(r["source"] == "script" and r["sysid"] == 255 for r in kinds(records, "setpoint"))
    assert abs(sim.vehicle.euler[0]) < 0.01 and abs(sim.vehicle.euler[1]) < 0.01


def test_programmatic_scenarios_take_the_same_defaults():
    scenario = scenario_from_dict(BASE)
    sim = Simulation(replace(scenario, offboard=replace(scenario.offboard, mode="")))
    sim.start()
    sim.advance_to(300)
    assert sim.vehicle.mode == "OFFBOARD"
