"""The Monitor: the setpoint filter's decisions and the alarms, from decoded messages (no sockets)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mavguard.config import DaemonConfig, DetectorConfig, FilterConfig
from mavguard.errors import ModelFileError
from mavguard.kinematics import body_to_euler_rates
from mavguard.monitor import Alarm, Decision, Monitor, MonitorSettings
from mavguard.statustext import CRITICAL, WARNING

VEHICLE = {"src_system": 1, "src_component": 1}
OFFBOARD = {"src_system": 255, "src_component": 190}


def heartbeat(armed=True, mav_type=2, custom_mode=6 << 16, src=VEHICLE):
    return {"mavpackettype": "HEARTBEAT", "type": mav_type, "autopilot": 12, "base_mode": 128 if armed else 0,
            "custom_mode": custom_mode, "system_status": 4, **src}


def attitude(ms, roll=0.0, pitch=0.0, yaw=0.0, p=0.0, q=0.0, r=0.0, src=VEHICLE):
    return {"mavpackettype": "ATTITUDE", "time_boot_ms": ms, "roll": roll, "pitch": pitch, "yaw": yaw,
            "rollspeed": p, "pitchspeed": q, "yawspeed": r, **src}


def setpoint(p, q_rate, r, mask=128, thrust=0.5, src=OFFBOARD, **kw):
    out = {"mavpackettype": "SET_ATTITUDE_TARGET", "time_boot_ms": 1234, "target_system": 1, "target_component": 1,
           "type_mask": mask, "q": [1.0, 0.0, 0.0, 0.0], "body_roll_rate": p, "body_pitch_rate": q_rate, "body_yaw_rate": r,
           "thrust": thrust, "thrust_body": [0.0, 0.0, 0.0], **src}
    out.update(kw)
    return out


def _flying(model, settings=MonitorSettings(), **att):
    mon = Monitor(model, settings)
    mon.on_message(heartbeat(), 0.0)
    mon.on_message(attitude(0, **att), 0.0)
    return mon


def _decision(out) -> Decision:
    (d,) = [o for o in out if isinstance(o, Decision)]
    return d


def _alarms(out) -> list[Alarm]:
    return [o for o in out if isinstance(o, Alarm)]


def test_a_certified_setpoint_is_forwarded_unchanged(quadrotor_model):
    mon = _flying(quadrotor_model)
    d = _decision(mon.on_message(setpoint(0.3, -0.2, 0.1), 0.01, "offboard"))
    assert (d.action, d.reason, d.setpoint) == ("forward", "certified", None)
    assert mon.counters["forwarded"] == 1


def test_an_unsafe_setpoint_is_replaced_with_a_valid_one(quadrotor_model, quadrotor_problem):
    mon = _flying(quadrotor_model)
    out = mon.on_message(setpoint(3.8, 0.2, 0.0, mask=128 | 4), 0.01, "offboard")
    d = _decision(out)
    assert d.action == "replace"
    sp = d.setpoint
    assert sp["type_mask"] == 128  # all three rates now commanded, attitude still ignored
    assert (sp["target_system"], sp["target_component"], sp["thrust"], sp["time_boot_ms"]) == (1, 1, 0.5, 1234)
    a = np.array([0, 0, 0, sp["body_roll_rate"], sp["body_pitch_rate"], sp["body_yaw_rate"]])  # level: Euler = body
    assert quadrotor_problem.true_valid(a[None])[0]
    (alarm,) = _alarms(out)
    assert alarm.kind == "replaced" and alarm.severity == WARNING and alarm.send and len(alarm.text) <= 50


@pytest.mark.parametrize("make, reason", [
    (lambda: setpoint(float("nan"), 0, 0), "nonfinite"),
    (lambda: setpoint(0.1, 0, 0, thrust=float("inf")), "nonfinite"),
    (lambda: setpoint(0.1, 0, 0, q=[1.0, float("nan"), 0.0, 0.0]), "nonfinite"),
])
def test_non_finite_setpoints_get_the_fallback_and_an_alarm(quadrotor_model, make, reason):
    mon = _flying(quadrotor_model, yaw=0.8)
    out = mon.on_message(make(), 0.01, "offboard")
    d = _decision(out)
    assert (d.action, d.reason) == ("fallback", reason)
    sp = d.setpoint
    assert [sp["body_roll_rate"], sp["body_pitch_rate"], sp["body_yaw_rate"]] == [0.0, 0.0, 0.0]
    assert all(math.isfinite(v) for v in [sp["thrust"], *sp["q"], *sp["thrust_body"]])
    assert sp["q"] == pytest.approx([math.cos(0.4), 0, 0, math.sin(0.4)])  # level at the current heading
    assert _alarms(out)[0].kind == "unchecked"


def test_stale_attitude_means_fallback_even_for_a_setpoint_that_was_fine(quadrotor_model):
    mon = _flying(quadrotor_model)
    assert _decision(mon.on_message(setpoint(0.2, 0, 0), 0.05, "offboard")).action == "forward"
    d = _decision(mon.on_message(setpoint(0.2, 0, 0), 0.5, "offboard"))  # the same setpoint, re-sent
    assert (d.action, d.reason) == ("fallback", "stale")
    alarms = mon.tick(0.5)
    assert [a.kind for a in alarms] == ["stale"]


def test_no_attitude_yet_is_unchecked(quadrotor_model):
    mon = Monitor(quadrotor_model)
    assert _decision(mon.on_message(setpoint(0.1, 0, 0), 0.0, "offboard")).reason == "no_attitude"


def test_state_outside_the_trained_box_is_unchecked(quadrotor_model):
    mon = _flying(quadrotor_model, roll=1.3)
    assert _decision(mon.on_message(setpoint(0.1, 0, 0), 0.01, "offboard")).reason == "outside_box"


def test_sender_not_on_the_allow_list_is_unchecked_and_drop_policy_drops(quadrotor_model):
    cfg = MonitorSettings(filter=FilterConfig(allow_senders=["255:190"], unchecked="drop"))
    mon = _flying(quadrotor_model, cfg)
    assert _decision(mon.on_message(setpoint(0.1, 0, 0), 0.01, "offboard")).action == "forward"
    d = _decision(mon.on_message(setpoint(0.1, 0, 0, src={"src_system": 7, "src_component": 1}), 0.02, "offboard"))
    assert (d.action, d.reason) == ("drop", "sender")
    assert mon.counters["dropped"] == 1


def test_quaternion_setpoints_are_forwarded_and_counted_or_blocked(quadrotor_model):
    mon = _flying(quadrotor_model)
    assert _decision(mon.on_message(setpoint(0, 0, 0, mask=7), 0.01, "offboard")).reason == "attitude_only"
    assert mon.counters["attitude_setpoints"] == 1
    mon = _flying(quadrotor_model, MonitorSettings(filter=FilterConfig(attitude_setpoints="block")))
    assert _decision(mon.on_message(setpoint(0, 0, 0, mask=7), 0.01, "offboard")).action == "drop"


def test_a_vehicle_of_another_type_is_a_mismatch(quadrotor_model):
    mon = Monitor(quadrotor_model)
    alarms = mon.on_message(heartbeat(mav_type=1), 0.0)  # fixed wing
    assert [a.kind for a in alarms] == ["mismatch"] and alarms[0].severity == CRITICAL
    mon.on_message(attitude(0), 0.0)
    assert _decision(mon.on_message(setpoint(0.1, 0, 0), 0.01, "offboard")).reason == "mismatch"


def test_a_model_of_another_problem_is_refused(quadrotor_model):
    from training.problems import get_problem

    other = dataclasses.replace(quadrotor_model, box=get_problem("bar2").box)
    with pytest.raises(ModelFileError, match="do not match the daemon"):
        Monitor(other)


def test_nothing_alarms_while_disarmed(quadrotor_model):
    mon = Monitor(quadrotor_model)
    mon.on_message(heartbeat(armed=False), 0.0)
    mon.on_message(attitude(0), 0.0)
    out = mon.on_message(setpoint(3.9, 0, 0), 0.01, "offboard")
    assert _decision(out).action == "replace"  # still filtered
    assert [a.send for a in _alarms(out)] == [False]


def test_alarms_are_rate_limited_per_kind(quadrotor_model):
    mon = _flying(quadrotor_model)
    sent = [a.send for k in range(10) for a in _alarms(mon.on_message(setpoint(3.9, 0, 0), 0.001 * k, "offboard"))]
    assert sent[0] and not any(sent[1:])
    assert mon.counters["replaced"] == 10 and mon.counters["alarms"] == 1 and mon.counters["alarms_held"] == 9


def test_spoofed_attitude_from_another_system_is_ignored(quadrotor_model):
    mon = _flying(quadrotor_model)
    mon.on_message(attitude(10, roll=1.4, src={"src_system": 42, "src_component": 1}), 0.01)
    assert mon.state.angles_rad[0] == 0.0 and mon.counters["foreign_attitude"] == 1


def test_a_sensor_fault_raises_a_critical_alarm_and_clears(quadrotor_model):
    cfg = MonitorSettings(detector=DetectorConfig(calibration_inputs=100, debounce=3, clear_after=10))
    mon = Monitor(quadrotor_model, cfg)
    mon.on_message(heartbeat(), 0.0)
    rng = np.random.default_rng(0)
    events = []
    for k in range(400):
        t = k * 0.01
        mon.on_message(setpoint(0.2, 0.0, 0.0), t, "offboard")
        bias = 1.5 if 200 <= k < 300 else 0.0  # gyro roll bias from t = 2 s to 3 s
        out = mon.on_message(attitude(int(t * 1000), roll=0.2 * t, p=0.2 + bias + rng.normal(0, 0.005)), t)
        events += [(k, a.kind, a.severity, a.text) for a in _alarms(out)]
    # the gyro against the angles (NIS), and the bias's onset as a rate step nobody commanded (tracking);
    # the critic's per-input standardized residual (about 5 expected sizes here) stays under its cutoff,
    # while the window check (mavguard.window) sees the onset and the end as jumps of the roll rate's
    # residual and clears when it is steady again (a steady offset is the NIS and tracking checks' to hold)
    faults = [e for e in events if e[1] in ("fault", "fault_cleared")]
    assert [e[1] for e in faults] == ["fault", "fault_cleared"] * 2
    assert all(e[3].startswith("MG FAULT critic window") and e[3].endswith(" p") for e in faults[::2])
    assert 200 <= faults[0][0] <= 205 and 300 <= faults[2][0] <= 305 and faults[0][2] == CRITICAL
    for family in ("sensor", "tracking"):
        mine = [e for e in events if e[1].startswith(family)]
        assert [e[1] for e in mine] == [family, f"{family}_cleared"]
        assert mine[0][2] == CRITICAL and 200 <= mine[0][0] <= 205
        assert mine[1][0] >= 300


def rc(roll=1500, pitch=1500, yaw=1500, src=VEHICLE):
    chans = {f"chan{i}_raw": 1500 for i in range(1, 9)}
    chans.update({f"chan{i}_raw": 65535 for i in range(9, 19)})
    chans.update(chan1_raw=roll, chan2_raw=pitch, chan4_raw=yaw, chan3_raw=1500)
    return {"mavpackettype": "RC_CHANNELS", "time_boot_ms": 0, "chancount": 8, "rssi": 255, **chans, **src}


def test_pilot_demand_that_would_leave_the_envelope_is_warned_in_acro_only(quadrotor_model):
    from mavguard.statustext import NOTICE

    mon = Monitor(quadrotor_model)
    mon.on_message(heartbeat(custom_mode=5 << 16), 0.0)  # PX4 ACRO: the sticks are rates
    mon.on_message(attitude(0), 0.0)
    assert mon.on_message(rc(roll=1700), 0.01) == []  # 0.4 of 3.5 rad/s: well inside
    (alarm,) = mon.on_message(rc(roll=2000), 0.02)  # full stick: 3.5 rad/s roll > 2.5
    assert alarm.kind == "envelope" and alarm.severity == NOTICE and alarm.send
    assert alarm.info["demand_rad_s"][0] == pytest.approx(3.5)
    assert mon.on_message(rc(roll=2000), 0.03) == []  # warned once per excursion
    mon.on_message(rc(), 0.04)
    assert [a.kind for a in mon.on_message(rc(roll=1000), 2.0)] == ["envelope"]
    stab = Monitor(quadrotor_model)
    stab.on_message(heartbeat(custom_mode=7 << 16), 0.0)  # STABILIZED: the sticks are angles
    stab.on_message(attitude(0), 0.0)
    assert stab.on_message(rc(roll=2000), 0.01) == []


def test_rc_demand_maps_pwm_to_rates_with_deadband_and_direction(quadrotor_model):
    mon = Monitor(quadrotor_model)
    mon.on_message(heartbeat(), 0.0)
    mon.on_message(rc(roll=1505, pitch=2000, yaw=1000), 0.0)
    np.testing.assert_allclose(mon.sticks.rates_rad_s, [0.0, 3.5, -2.0])  # in the deadband; pitch back = nose up


def test_measured_state_outside_the_envelope_is_warned_once_per_excursion(quadrotor_model):
    mon = Monitor(quadrotor_model)
    mon.on_message(heartbeat(), 0.0)
    kinds = []
    for k in range(40):
        p = 4.0 if 10 <= k < 25 else 0.0  # gyro roll rate beyond |p| < 3.5
        out = mon.on_message(attitude(10 * k, p=p, roll=0.0), 0.01 * k)
        kinds += [(k, a.kind) for a in out]
    outside = [k for k, kind in kinds if kind == "outside"]
    assert len(outside) == 1 and 10 <= outside[0] < 25


def test_a_critic_that_can_vouch_for_almost_nothing_is_said_at_start(quadrotor_model):
    import dataclasses

    good = Monitor(quadrotor_model)
    assert 0.1 < good.filter.certifiable_share < 0.6 and not any("certifiable" in n for n in good.notes)
    stats = dict(quadrotor_model.error_stats, mean_weighted_err=0.5, sigma_err=0.2, r_err_max=2.0, source="3-fold")
    poor = Monitor(dataclasses.replace(quadrotor_model, error_stats=stats))
    assert poor.filter.error_bound == pytest.approx(0.5 + 4 * 0.2)
    assert poor.filter.certifiable_share < 0.05
    assert any("3-fold" in n and "certifiable" in n for n in poor.notes)


def test_deferring_the_rest_of_an_attitude_sample_changes_no_outcome(quadrotor_model):
    """The daemon decides a setpoint that came with an ATTITUDE before that sample's Kalman filter
    and detector run (Monitor.flush); decisions, alarms and the estimated state are the same as
    when every sample is finished at once (replay, tests)."""
    rng = np.random.default_rng(8)
    msgs = [(heartbeat(), 0.0, "vehicle")]
    for k in range(1, 600):
        t = 0.01 * k
        roll, pitch = 0.3 * math.sin(t), 0.2 * math.cos(1.3 * t)
        p = 0.3 * math.cos(t) + (1.5 if 4.0 <= t < 4.5 else 0.0)  # a gyro bias for the sensor check
        msgs.append((attitude(10 * k, roll, pitch, 0.1, p, -0.26 * math.sin(1.3 * t), 0.0), t, "vehicle"))
        if k % 2 == 0:
            msgs.append((setpoint(*rng.uniform(-3.0, 3.0, 3)), t + 0.001, "offboard"))

    def run(defer):
        mon = Monitor(quadrotor_model, MonitorSettings.of(DaemonConfig()))
        mon.defer = defer
        out = []
        for msg, t, origin in msgs:
            out += mon.on_message(msg, t, origin)
            if defer and origin == "offboard":
                out += mon.flush()  # as the daemon: once nothing is waiting
        out += mon.flush()
        return out, mon

    now, mon_now = run(False)
    later, mon_later = run(True)
    key = lambda o: (type(o).__name__, o.kind if isinstance(o, Alarm) else o.action, round(o.t_s, 6),
                     None if isinstance(o, Alarm) or o.setpoint is None else round(o.setpoint["body_roll_rate"], 9))
    assert sorted(map(key, now)) == sorted(map(key, later))
    assert any(isinstance(o, Alarm) and o.kind == "sensor" for o in now)  # the detector did run
    assert mon_now.counters == mon_later.counters
    np.testing.assert_array_equal(mon_now.state.euler_rates_kf_rad_s, mon_later.state.euler_rates_kf_rad_s)


def test_the_selector_settings_come_from_the_filter_config_by_name():
    from mavguard.setpoint_filter import selector_settings

    cfg = FilterConfig(mode="paper", candidates=8, line_candidates=2, sigma_alpha=0.3, state_perturbations=1,
                       sigma_state=0.01, path_points=5, margin_lipschitz=2.0, max_path_checks=3, seed=9, error_bound=0.5)
    s = selector_settings(cfg, 0.07, 0.09)
    assert (s.mode, s.candidates, s.line_candidates, s.sigma_alpha, s.state_perturbations, s.sigma_state, s.path_points,
            s.margin_lipschitz, s.max_path_checks, s.seed) == ("paper", 8, 2, 0.3, 1, 0.01, 5, 2.0, 3, 9)
    assert (s.error_bound, s.candidate_bound) == (0.07, 0.09)  # the bounds in force, not the config's override


def test_a_configured_error_bound_is_the_bound_for_requests_and_replacements(quadrotor_model):
    mon = Monitor(quadrotor_model, MonitorSettings(filter=FilterConfig(error_bound=0.05)))
    assert (mon.filter.error_bound, mon.filter.candidate_bound) == (0.05, 0.05)
    default = Monitor(quadrotor_model)
    assert default.filter.candidate_bound >= default.filter.error_bound > 0.0



def _fly_a_rate_loop(model, period_s, latency_s, stall_every_s=None, seconds=6.0, seed=5, amplitude=0.6):
    """A first-order rate loop (1 kHz, the tracking check's time constants) flying whatever the
    Monitor lets through, ``latency_s`` after it is let through; setpoints every ``period_s`` in
    there-and-back pairs, ATTITUDE at 100 Hz. With ``stall_every_s``, the vehicle's link stalls for
    50 ms that often, as a starved simulator does: the vehicle flies on with the command it has,
    the setpoints sent meanwhile arrive together at the end (the last one is flown), and so do the
    ATTITUDE samples. Returns the alarms' kinds."""
    mon = Monitor(model, MonitorSettings(detector=DetectorConfig(calibration_inputs=100)))
    mon.on_message(heartbeat(), 0.0)
    rng = np.random.default_rng(seed)
    tau = np.array(DetectorConfig().rate_time_constants_s)
    angles, w, flown, queue, held = np.zeros(3), np.zeros(3), np.zeros(3), [], []
    kinds, pair = [], np.zeros(3)
    stall_ms = None if stall_every_s is None else round(stall_every_s * 1000)
    for ms in range(int(seconds * 1000)):
        t = ms / 1000.0
        stalled = stall_ms is not None and ms > 1000 and ms % stall_ms < 50
        if ms % round(period_s * 1000) == 0:
            k = ms // round(period_s * 1000)
            pair = rng.uniform(-amplitude, amplitude, 3) if k % 2 == 0 else -pair
            d = _decision(mon.on_message(setpoint(*pair), t, "offboard"))
            if d.action in ("forward", "replace"):
                rates = pair if d.setpoint is None else [d.setpoint[f] for f in ("body_roll_rate", "body_pitch_rate", "body_yaw_rate")]
                queue.append((t + latency_s, np.array(rates, float)))
        while queue and queue[0][0] <= t and not stalled:
            flown = queue.pop(0)[1]
        w = w + (flown - w) * -np.expm1(-0.001 / tau)
        angles = angles + np.array(body_to_euler_rates(angles[0], angles[1], *w)) * 0.001
        if ms % 10 == 0:
            p, q, r = w + rng.normal(0.0, 0.005, 3)
            held.append(attitude(ms, *angles, p=p, q=q, r=r))
        if not stalled:
            for msg in held:
                kinds += [a.kind for a in _alarms(mon.on_message(msg, t))]
            held = []
    return kinds


@pytest.mark.parametrize("period_s, latency_s, stall_every_s", [(0.008, 0.0, None), (0.02, 0.015, None), (0.008, 0.0, 0.4)],
                         ids=["two setpoints a sample", "late delivery", "a stalling link"])
def test_the_tracking_check_counts_every_command_that_may_have_been_flown(quadrotor_model, period_s, latency_s, stall_every_s):
    """Setpoints faster than ATTITUDE (a sender at 125 Hz), delivered late, or a link that stalls
    (a loaded machine): the vehicle flew commands that the one in force when a sample comes does
    not show. Nothing is wrong: no FAULT."""
    kinds = _fly_a_rate_loop(quadrotor_model, period_s, latency_s, stall_every_s, amplitude=3.0)
    assert not [k for k in kinds if k in ("tracking", "fault", "sensor", "frozen")], kinds
