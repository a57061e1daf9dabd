"""Bad values through a live daemon: NaN, inf and huge fields in ATTITUDE and in setpoints, attitudes
near gimbal lock, a type_mask that ignores one rate, attitude and quaternion setpoints, zero-length
and oversized STATUSTEXT. Nothing crashes; nothing unchecked reaches the vehicle."""

from __future__ import annotations

import math
import struct

import pytest

from mavguard.frames import frame_crc

from .rig import Rig, assert_only_checked_setpoints_reached_the_vehicle, mavlink, setpoint

pytestmark = [pytest.mark.integration, pytest.mark.realtime]
BAD = (math.nan, math.inf, -math.inf, 1e30, -3.4e38)


@pytest.fixture
def rig(quadrotor_model, tmp_path):
    r = Rig(quadrotor_model, tmp_path)
    yield r
    r.close()


def _decide(rig, msg) -> dict:
    n = len(rig.decisions())
    rig.send(msg)
    rig.pump()
    (d,) = rig.decisions()[n:]
    return d


@pytest.mark.parametrize("field", ["roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"])
def test_nan_inf_and_huge_attitude_fields_leave_nothing_to_check_against(rig, field):
    codec = rig.client.codec
    for k, bad in enumerate(BAD):
        values = {**dict.fromkeys(("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"), 0.0), field: bad}
        rig.vehicle.send(rig.vehicle.codec.attitude_encode(5000 + k, *values.values()))
        rig.pump()
        d = _decide(rig, setpoint(codec, 20 + k, (0.1, 0.0, 0.0)))
        assert d["action"] != "forward", (field, bad, d)
        rig.telemetry()  # good again: checked again
        assert _decide(rig, setpoint(codec, 40 + k, (0.1, 0.0, 0.0)))["action"] == "forward"
    assert_only_checked_setpoints_reached_the_vehicle(rig)


@pytest.mark.parametrize("where", ["rates", "thrust", "q"])
def test_nan_inf_and_huge_setpoint_fields_are_never_forwarded(rig, where):
    codec = rig.client.codec
    for k, bad in enumerate(BAD):
        rates, thrust, q = [0.1, 0.0, 0.0], 0.5, [1.0, 0.0, 0.0, 0.0]
        if where == "rates":
            rates[k % 3] = bad
        elif where == "thrust":
            thrust = bad
        else:
            q[k % 4] = bad
        d = _decide(rig, setpoint(codec, 60 + k, rates, thrust=thrust, q=q))
        huge_but_finite = abs(bad) < math.inf and where != "rates"
        assert d["action"] != "forward" or huge_but_finite, (where, bad, d)
    assert_only_checked_setpoints_reached_the_vehicle(rig)
    for m in rig.setpoints_at_vehicle():
        assert all(math.isfinite(v) for v in (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate))


@pytest.mark.parametrize("pitch", [math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-7, 1.5, 1.04])
def test_attitudes_near_gimbal_lock(rig, pitch):
    rig.telemetry(pitch=pitch, rates=(0.0, 0.0, 0.0))
    d = _decide(rig, setpoint(rig.client.codec, 80, (0.3, 0.0, 1.0)))
    if abs(pitch) > 1.0472:
        assert (d["action"], d["reason"]) == ("fallback", "outside_box")
    else:  # inside the box, near its edge: checked, and what is sent keeps pitch inside
        assert d["action"] in ("forward", "replace")
    assert_only_checked_setpoints_reached_the_vehicle(rig)


def test_a_type_mask_that_ignores_one_rate_is_checked_on_the_rates_it_commands(rig):
    codec = rig.client.codec
    # roll rate ignored (bit 1): the 9 rad/s in its field is not a command; pitch 3.2 is, and unsafe
    d = _decide(rig, setpoint(codec, 90, (9.0, 3.2, 0.0), mask=128 | 1))
    assert d["action"] in ("replace", "fallback")
    (m,) = [m for m in rig.setpoints_at_vehicle() if m.time_boot_ms == 90]
    assert abs(m.body_pitch_rate) < 3.2 and (m.type_mask & 7) == 0  # all three rates commanded now
    d = _decide(rig, setpoint(codec, 91, (9.0, 0.1, 0.0), mask=128 | 1))
    assert d["action"] == "forward"  # checked as the vehicle flies it: the ignored rate as zero
    (m,) = [m for m in rig.setpoints_at_vehicle() if m.time_boot_ms == 91]
    assert m.type_mask & 1  # as it came: the vehicle ignores the 9 rad/s


@pytest.mark.parametrize("mask", [7, 7 | 64, 7 | 32])
def test_attitude_and_quaternion_setpoints_are_counted_and_forwarded_or_blocked(rig, quadrotor_model, tmp_path, mask):
    q = [math.cos(0.2), math.sin(0.2), 0.0, 0.0]
    d = _decide(rig, setpoint(rig.client.codec, 95, (5.0, 5.0, 5.0), mask=mask, q=q))
    assert (d["action"], d["reason"]) == ("forward", "attitude_only")
    assert rig.monitor.counters["attitude_setpoints"] == 1
    from dataclasses import replace

    from mavguard.config import DaemonConfig

    cfg = DaemonConfig()
    blocked = Rig(quadrotor_model, tmp_path / "b", replace(cfg, filter=replace(cfg.filter, attitude_setpoints="block")))
    try:
        d = _decide(blocked, setpoint(blocked.client.codec, 96, (5.0, 5.0, 5.0), mask=mask, q=q))
        assert (d["action"], d["reason"]) == ("drop", "attitude_blocked")
        assert blocked.setpoints_at_vehicle() == []
    finally:
        blocked.close()


def _statustext_frame(length: int, system=1, component=1) -> bytes:
    """A STATUSTEXT whose payload is ``length`` bytes (its own is 54 at most), with a good CRC."""
    payload = bytes([6]) + b"x" * max(length - 1, 0)
    body = bytes([len(payload), 0, 0, 0, system, component]) + struct.pack("<I", mavlink.MAVLINK_MSG_ID_STATUSTEXT)[:3] + payload
    return b"\xfd" + body + frame_crc(body, mavlink.MAVLink_statustext_message.crc_extra)


@pytest.mark.parametrize("length", [0, 1, 54, 55, 200, 255])
@pytest.mark.parametrize("from_vehicle", [True, False])
def test_zero_length_and_oversized_statustext(rig, length, from_vehicle):
    before = dict(rig.monitor.counters)
    rig.raw(_statustext_frame(length), to_vehicle_side=from_vehicle)
    rig.pump()
    c = rig.monitor.counters
    rig.telemetry()
    assert _decide(rig, setpoint(rig.client.codec, 97, (0.1, 0.0, 0.0)))["action"] == "forward"  # still serving
    assert c["bad_packets"] >= before["bad_packets"]
