"""sitl_mock's pure core: kinematics, the rate loop, type_mask handling, modes, timeouts.

No sockets, no sleeps: the vehicle and the simulation are stepped with explicit ticks.
"""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl_mock import messages as m
from sitl_mock.modes import heartbeat_mode, mode_from_command, mode_from_set_mode
from sitl_mock.pilot import Pilot
from sitl_mock.scenario import PilotConfig, StickKeyframe, VehicleConfig
from sitl_mock.vehicle import (Vehicle, body_to_euler_rates, euler_from_quat, euler_to_body_rates,
                               quat_from_euler, wrap_pi)

DT = 0.001
CENTRED = (0.0, 0.0, 0.0, 0.0)
angle = st.floats(-1.4, 1.4)
rate = st.floats(-4.0, 4.0)


def setpoint(p=0.0, q=0.0, r=0.0, thrust=0.5, type_mask=128, quat=(1.0, 0.0, 0.0, 0.0),
             thrust_body=(0.0, 0.0, 0.0), target=(1, 1)):
    return m.SetpointIn(255, 190, target[0], target[1], type_mask, quat, p, q, r, thrust,
                        thrust_body, 0.0)


def run(vehicle, t0_s, duration_s, sticks=CENTRED):
    """Step ``vehicle`` from ``t0_s`` for ``duration_s``; returns the end time."""
    n = round(duration_s / DT)
    for i in range(n):
        vehicle.step(DT, t0_s + i * DT, sticks)
    return t0_s + n * DT


def offboard_vehicle(autopilot="px4", **config):
    vehicle = Vehicle(VehicleConfig(autopilot=autopilot, **config))
    vehicle.apply_setpoint(setpoint(), 0.0)
    vehicle.arm(True)
    mode = "OFFBOARD" if autopilot == "px4" else "GUIDED"
    assert vehicle.set_mode(mode, 0.0) == (m.RESULT_ACCEPTED, "mode " + mode)
    return vehicle


# ---- kinematics ---------------------------------------------------------------------------

@given(angle, angle, rate, rate, rate)
def test_euler_rates_round_trip(roll, pitch, p, q, r):
    euler_rates = body_to_euler_rates(roll, pitch, p, q, r)
    back = euler_to_body_rates(roll, pitch, *euler_rates)
    assert back == pytest.approx((p, q, r), abs=1e-9)


@given(st.floats(-3.1, 3.1), angle, st.floats(-3.1, 3.1))
def test_quaternion_euler_round_trip(roll, pitch, yaw):
    assert euler_from_quat(quat_from_euler(roll, pitch, yaw)) == pytest.approx((roll, pitch, yaw),
                                                                               abs=1e-9)


@given(st.floats(-1e3, 1e3) | st.sampled_from([math.pi, -math.pi, -math.pi - 4.4e-16,
                                                math.nextafter(-math.pi, -4.0), 3 * math.pi]))
def test_wrap_pi_stays_in_the_half_open_interval(a):
    w = wrap_pi(a)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.remainder(w - a, 2 * math.pi), 0.0, abs_tol=1e-9)


def test_gimbal_lock_is_an_error_not_a_division_by_zero():
    with pytest.raises(ValueError, match="gimbal lock"):
        body_to_euler_rates(0.0, math.pi / 2, 0.1, 0.2, 0.3)


@settings(max_examples=25, deadline=None)
@given(st.floats(-0.8, 0.8), st.floats(-0.8, 0.8), rate, rate, rate)
def test_quaternion_integration_follows_the_euler_rate_equations(roll, pitch, p, q, r):
    """Integrate phi/theta/psi with the textbook Euler-rate ODE (RK4) and compare with the
    vehicle's exact quaternion steps, for constant body rates over 0.1 s."""
    vehicle = Vehicle(VehicleConfig(initial_attitude_rad=(roll, pitch, 0.0)))
    vehicle.rates = (p, q, r)
    vehicle.cmd = (p, q, r)
    for _ in range(100):
        vehicle.integrate(DT)
    state = (roll, pitch, 0.0)
    h = DT / 10
    for _ in range(1000):
        def f(s):
            return body_to_euler_rates(s[0], s[1], p, q, r)
        k1 = f(state)
        k2 = f([s + h / 2 * k for s, k in zip(state, k1)])
        k3 = f([s + h / 2 * k for s, k in zip(state, k2)])
        k4 = f([s + h * k for s, k in zip(state, k3)])
        state = [s + h / 6 * (a + 2 * b + 2 * c + d) for s, a, b, c, d in zip(state, k1, k2, k3, k4)]
    got = vehicle.euler
    assert [math.remainder(g - s, 2 * math.pi) for g, s in zip(got, state)] == pytest.approx(
        [0.0, 0.0, 0.0], abs=1e-6)


# ---- the rate loop and type_mask --------------------------------------------------------

def test_rate_loop_is_first_order_with_the_configured_time_constants():
    taus = (0.05, 0.08, 0.2)
    vehicle = offboard_vehicle(rate_time_constant_s=taus)
    vehicle.apply_setpoint(setpoint(1.0, -2.0, 0.5), 0.0)
    checks = []
    for k in range(1, 601):
        vehicle.step(DT, (k - 1) * DT, CENTRED)
        t = k * DT
        if k in (50, 80, 200, 600):
            checks.append((t, vehicle.rates))
    for t, rates in checks:
        expected = [c * -math.expm1(-t / tau) for c, tau in zip((1.0, -2.0, 0.5), taus)]
        assert rates == pytest.approx(expected, rel=1e-9, abs=1e-12)
    # after exactly one time constant, 1 - 1/e of the way
    assert checks[0][1][0] == pytest.approx(1 - math.exp(-1), rel=1e-9)


def test_ignored_and_nan_axes_hold_the_current_rate_as_px4_does():
    vehicle = offboard_vehicle()
    vehicle.apply_setpoint(setpoint(0.5, 0.5, 0.5), 0.0)
    t = run(vehicle, 0.0, 1.0)
    held = vehicle.rates
    # roll rate ignored by bit 1, pitch rate NaN: both hold; yaw follows its new command
    accepted, _ = vehicle.apply_setpoint(setpoint(5.0, math.nan, 0.0, type_mask=128 | 1), t)
    assert accepted
    run(vehicle, t, 0.5)
    assert vehicle.rates[0] == pytest.approx(held[0], abs=1e-12)
    assert vehicle.rates[1] == pytest.approx(held[1], abs=1e-12)
    assert abs(vehicle.rates[2]) < 0.01


def test_a_setpoint_that_ignores_attitude_and_all_rates_is_refused():
    vehicle = offboard_vehicle()
    accepted, reason = vehicle.apply_setpoint(setpoint(1.0, 1.0, 1.0, type_mask=128 | 7), 0.0)
    assert not accepted and "ignores attitude and all body rates" in reason


def test_thrust_bits():
    vehicle = offboard_vehicle()
    vehicle.apply_setpoint(setpoint(thrust=0.7), 0.0)
    vehicle.apply_setpoint(setpoint(thrust=0.1, type_mask=128 | 64), 0.0)  # throttle ignored
    run(vehicle, 0.0, 0.01)
    assert vehicle.thrust == pytest.approx(0.7)
    vehicle.apply_setpoint(setpoint(thrust=0.1, type_mask=128 | 32, thrust_body=(0, 0, -0.4)), 0.01)
    run(vehicle, 0.01, 0.01)
    assert vehicle.thrust == pytest.approx(0.4)


def test_attitude_setpoint_when_bit_128_is_clear():
    vehicle = offboard_vehicle()
    target = (0.3, -0.2, 0.5)
    t = 0.0
    for _ in range(40):  # 4 s of setpoints at 10 Hz
        vehicle.apply_setpoint(setpoint(type_mask=0, quat=quat_from_euler(*target)), t)
        t = run(vehicle, t, 0.1)
    assert vehicle.euler == pytest.approx(target, abs=1e-3)
    assert vehicle.target_q is not None


def test_offboard_timeout_levels_the_vehicle():
    vehicle = offboard_vehicle(offboard_timeout_s=0.5, rate_time_constant_s=(0.1, 0.1, 0.1))
    vehicle.apply_setpoint(setpoint(0.6, -0.4, 0.3), 0.0)
    t = run(vehicle, 0.0, 1.0)
    # the setpoint was taken at 0.0 and is stale after 0.5 s: levelling began then
    assert vehicle.control == "offboard_timeout"
    t = run(vehicle, t, 2.0)
    roll, pitch, _ = vehicle.euler
    assert abs(roll) < 0.01 and abs(pitch) < 0.01
    assert max(abs(w) for w in vehicle.rates) < 0.05


def test_timeout_starts_exactly_after_offboard_timeout_s():
    vehicle = offboard_vehicle(offboard_timeout_s=0.5)
    vehicle.apply_setpoint(setpoint(0.2), 0.0)
    vehicle.step(DT, 0.5, CENTRED)
    assert vehicle.control == "offboard"
    vehicle.step(DT, 0.501, CENTRED)
    assert vehicle.control == "offboard_timeout"


def test_px4_refuses_offboard_without_a_setpoint_stream_ardupilot_does_not():
    px4 = Vehicle(VehicleConfig(autopilot="px4"))
    result, reason = px4.set_mode("OFFBOARD", 5.0)
    assert result == m.RESULT_TEMPORARILY_REJECTED and "setpoint" in reason
    px4.apply_setpoint(setpoint(), 4.9)
    assert px4.set_mode("OFFBOARD", 5.0)[0] == m.RESULT_ACCEPTED
    ardupilot = Vehicle(VehicleConfig(autopilot="ardupilot", initial_mode="STABILIZE"))
    assert ardupilot.set_mode("GUIDED", 5.0)[0] == m.RESULT_ACCEPTED
    assert ardupilot.set_mode("OFFBOARD", 5.0)[0] == m.RESULT_DENIED


def test_stabilized_and_acro_follow_the_sticks():
    stab = Vehicle(VehicleConfig(max_tilt_rad=0.5))
    stab.arm(True)
    run(stab, 0.0, 3.0, sticks=(0.4, -0.6, 0.0, 0.5))
    assert stab.euler[:2] == pytest.approx((0.2, -0.3), abs=1e-3)
    assert stab.thrust == 0.5
    acro = Vehicle(VehicleConfig(initial_mode="ACRO", acro_rate_rad_s=(2.0, 2.0, 1.0)))
    acro.arm(True)
    run(acro, 0.0, 1.0, sticks=(0.5, 0.25, -1.0, 0.5))
    assert acro.rates == pytest.approx((1.0, 0.5, -1.0), abs=1e-3)


def test_pilot_keyframes_step_and_linear():
    frames = (StickKeyframe(1.0, roll=0.0, throttle=0.2), StickKeyframe(3.0, roll=1.0, throttle=0.6))
    step = Pilot(PilotConfig("step", frames))
    linear = Pilot(PilotConfig("linear", frames))
    assert step.sticks(0.5) == (0.0, 0.0, 0.0, 0.0)
    assert step.sticks(2.0) == (0.0, 0.0, 0.0, 0.2)
    assert linear.sticks(2.0) == pytest.approx((0.5, 0.0, 0.0, 0.4))
    assert linear.sticks(10.0) == (1.0, 0.0, 0.0, 0.6)


# ---- mode encodings -----------------------------------------------------------------------

def test_px4_and_ardupilot_mode_encodings_agree_with_pymavlink():
    import sitl_mock  # noqa: F401  (MAVLINK20 before pymavlink)
    from pymavlink import mavutil

    for autopilot, autopilot_id, modes in (("px4", 12, ("OFFBOARD", "STABILIZED", "ACRO")),
                                           ("ardupilot", 3, ("GUIDED", "STABILIZE", "ACRO"))):
        for mode in modes:
            base, custom = heartbeat_mode(autopilot, mode, armed=True)
            hb = mavutil.mavlink.MAVLink_heartbeat_message(2, autopilot_id, base, custom, 4, 3)
            assert mavutil.mode_string_v10(hb) == mode
            assert base & 128  # armed
    assert heartbeat_mode("px4", "OFFBOARD", False)[1] == 6 << 16
    assert heartbeat_mode("ardupilot", "GUIDED", False)[1] == 4
    # what pymavlink's set_mode sends (px4_map: base, main, sub) decodes back
    for name in ("OFFBOARD", "STABILIZED", "ACRO"):
        assert mode_from_command("px4", *mavutil.px4_map[name]) == name
    assert mode_from_command("ardupilot", 1, 1, 0) == "ACRO"
    assert mode_from_command("ardupilot", 0, 1, 0) is None  # no CUSTOM_MODE_ENABLED flag
    assert mode_from_set_mode("px4", 1, 7 << 16) == "STABILIZED"
    assert mode_from_set_mode("ardupilot", 1, 4) == "GUIDED"
