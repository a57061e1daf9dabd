"""Decoding: raw MAVLink units and bits end at the edge (PWM µs, time_boot_ms, base_mode, type_mask)."""

from __future__ import annotations

import math

import pytest

from mavguard.config import RcConfig
from mavguard.decode import (IGNORE_ATTITUDE, USE_THRUST_BODY, AttitudeDecoder, decode_heartbeat, decode_setpoint,
                             decode_sticks, fallback_fields, replaced_fields)


def attitude(ms, roll=0.1, **kw):
    return {"mavpackettype": "ATTITUDE", "time_boot_ms": ms, "roll": roll, "pitch": -0.2, "yaw": 3.0,
            "rollspeed": 0.5, "pitchspeed": -0.25, "yawspeed": 1.0, "src_system": 1, "src_component": 1, **kw}


def rc(roll=1500, pitch=1500, yaw=1500, **kw):
    return {"mavpackettype": "RC_CHANNELS", "chan1_raw": roll, "chan2_raw": pitch, "chan3_raw": 1500,
            "chan4_raw": yaw, **kw}


def setpoint(mask, **kw):
    out = {"mavpackettype": "SET_ATTITUDE_TARGET", "time_boot_ms": 77, "target_system": 1, "target_component": 1,
           "type_mask": mask, "q": [1.0, 0.0, 0.0, 0.0], "body_roll_rate": 0.4, "body_pitch_rate": -0.3,
           "body_yaw_rate": 0.2, "thrust": 0.6, "thrust_body": [0.1, 0.0, 0.0], "src_system": 255, "src_component": 190}
    out.update(kw)
    return out


def test_time_boot_ms_becomes_seconds_and_steps_from_the_integer_milliseconds():
    dec = AttitudeDecoder()
    first = dec.decode(attitude(1000), 5.0)
    assert (first.t_s, first.vehicle_t_s, first.dt_s) == (5.0, 1.0, None)
    steps = [dec.decode(attitude(1000 + 10 * k), 5.0).dt_s for k in range(1, 200)]
    assert set(steps) == {0.01}  # one dt for a fixed rate, not a spread of float round-offs
    assert (first.roll_rad, first.p_rad_s, first.r_rad_s) == (0.1, 0.5, 1.0)


def test_a_non_finite_sample_is_refused_and_leaves_the_clock_alone():
    dec = AttitudeDecoder()
    dec.decode(attitude(1000), 0.0)
    assert dec.decode(attitude(1010, roll=math.nan), 0.0) is None
    assert dec.decode(attitude(1020, rollspeed=None), 0.0) is None
    assert dec.decode(attitude(1030), 0.0).dt_s == pytest.approx(0.03)


def test_base_mode_armed_bit_and_autopilot():
    hb = decode_heartbeat({"mavpackettype": "HEARTBEAT", "type": 2, "autopilot": 12, "base_mode": 128 | 64 | 1,
                           "custom_mode": 7, "src_system": 3, "src_component": 1})
    assert (hb.armed, hb.mav_type, hb.custom_mode, hb.sender, hb.from_autopilot) == (True, 2, 7, (3, 1), True)
    gcs = decode_heartbeat({"mavpackettype": "HEARTBEAT", "type": 6, "autopilot": 8, "base_mode": 64 | 16 | 1})
    assert (gcs.armed, gcs.from_autopilot) == (False, False)


def test_pwm_microseconds_become_deflections_with_deadband_and_clamp():
    cfg = RcConfig(deadband_us=10)
    s = decode_sticks(rc(roll=1505, pitch=2000, yaw=1000), cfg)
    assert (s.roll, s.pitch, s.yaw) == (0.0, 1.0, -1.0)
    s = decode_sticks(rc(roll=1755, pitch=2100, yaw=1255), cfg)
    assert s.roll == pytest.approx(245 / 490) and s.pitch == 1.0 and s.yaw == pytest.approx(-235 / 490)
    assert decode_sticks(rc(yaw=65535), cfg) is None and decode_sticks(rc(pitch=0), cfg) is None
    assert decode_sticks(rc(), RcConfig(yaw_channel=9)) is None  # a channel the message does not carry


@pytest.mark.parametrize("mask, ignored", [(0, (False, False, False)), (1, (True, False, False)),
                                           (2 | 128, (False, True, False)), (4 | 64, (False, False, True)),
                                           (7, (True, True, True))])
def test_type_mask_ignore_bits(mask, ignored):
    sp = decode_setpoint(setpoint(mask), 2.0)
    assert sp.ignored == ignored and sp.attitude_only == all(ignored) and sp.finite
    assert sp.body_rates_rad_s == [0.0 if i else v for v, i in zip([0.4, -0.3, 0.2], ignored)]
    assert sp.requested_rad_s == (0.4, -0.3, 0.2)
    assert replaced_fields(sp, [1.0, 2.0, 3.0])["type_mask"] == mask & ~7


def test_setpoint_numbers_must_all_be_finite():
    assert not decode_setpoint(setpoint(0, q=[1.0, math.nan, 0.0, 0.0]), 0.0).finite
    assert not decode_setpoint(setpoint(0, body_yaw_rate=None), 0.0).finite
    sp = decode_setpoint(setpoint(0, thrust_body=None), 0.0)
    assert sp.finite and sp.fields["thrust_body"] == [0.0, 0.0, 0.0]
    assert decode_setpoint(setpoint(0, thrust=math.inf), 0.0).thrust is None


def test_fallback_fields_bits():
    level = fallback_fields(setpoint(USE_THRUST_BODY | 7 | IGNORE_ATTITUDE), True, math.pi / 2, 0.4)
    assert level["type_mask"] == USE_THRUST_BODY  # rates commanded (zero), attitude used, thrust vector kept
    assert level["q"] == pytest.approx([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    hold = fallback_fields(setpoint(USE_THRUST_BODY, thrust_body=[math.nan, 0, 0]), False, 1.0, 0.4)
    assert hold["type_mask"] == IGNORE_ATTITUDE and hold["thrust_body"] == [0.0, 0.0, 0.0]
    assert (hold["time_boot_ms"], hold["target_system"], hold["thrust"]) == (77, 1, 0.4)
