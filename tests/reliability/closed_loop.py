"""A lockstep sitl_mock flight with the Monitor in the loop: the vehicle flies what the filter sends.

Every byte goes through real MAVLink encoding: the simulator's telemetry is encoded by its codec
and parsed by pymavlink for the Monitor; the companion's SET_ATTITUDE_TARGET is packed by
pymavlink and parsed again; what the filter lets through (the request's bytes, or the
replacement packed as the daemon's component) is decoded by the simulator's codec. The clock is
the simulator's, so a run depends only on its seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mavguard  # noqa: F401  (MAVLink 2 before pymavlink is imported)
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavguard.monitor import Decision, Monitor
from sitl_mock.codec import Codec
from sitl_mock.scenario import scenario_from_dict
from sitl_mock.simulation import Simulation

SETPOINT_RATE_HZ = 50


def held_roll_scenario(seed: int = 11, duration_s: float = 4.0) -> dict:
    """A PX4 quadrotor armed in OFFBOARD at 0.5 s; the companion is the test, not the script."""
    return {"name": "held_roll", "seed": seed, "duration_s": duration_s,
            "vehicle": {"autopilot": "px4", "rate_time_constant_s": [0.05, 0.05, 0.1], "offboard_timeout_s": 1.0},
            "telemetry": {"attitude_rate_hz": 100},
            "sensors": {"gyro_noise_rad_s": 0.005, "attitude_noise_rad": 0.002},
            "offboard": {"sender_sysid": 255, "sender_compid": 190, "rate_hz": 50, "arm_s": 0.3, "mode_s": 0.4,
                         "mode": "OFFBOARD", "segments": []}}


@dataclass
class Flight:
    decisions: list = field(default_factory=list)
    """``(t_s, Decision, sent body rates or None)`` per setpoint."""
    states: list = field(default_factory=list)
    """``(t_s, roll, pitch, yaw)`` of the true attitude at every physics tick."""

    def switches(self) -> int:
        """Changes between a replacement and a fallback from one setpoint to the next."""
        kinds = [d.action for _, d, _ in self.decisions if d.action in ("replace", "fallback")]
        return sum(a != b for a, b in zip(kinds, kinds[1:]))


def fly(model, request_rad_s, start_s: float, end_s: float, duration_s: float = 4.0, seed: int = 11,
        settings=None) -> Flight:
    """Fly ``request_rad_s`` (body rates, type_mask 128) from ``start_s`` to ``end_s`` through the
    Monitor, zero rates from 0.1 s before and after."""
    sim = Simulation(scenario_from_dict(held_roll_scenario(seed, duration_s)), seed=seed)
    monitor = Monitor(model) if settings is None else Monitor(model, settings)
    sim_codec = Codec()
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    companion = mavlink.MAVLink(None, 255, 190)
    guard = mavlink.MAVLink(None, 1, 191)
    flight = Flight()
    every = sim.physics_rate_hz // SETPOINT_RATE_HZ
    end_tick = round(duration_s * sim.physics_rate_hz)
    outs = sim.start()
    while sim.tick < end_tick:
        t_s = sim.t_s
        for out in outs:
            for msg in rx.parse_buffer(sim_codec.encode(out)) or []:
                monitor.on_message(msg, t_s, "vehicle")
        if sim.tick % every == 0 and t_s >= 0.1:  # PX4 enters OFFBOARD only once setpoints stream
            request = request_rad_s if start_s <= t_s < end_s else (0.0, 0.0, 0.0)
            sent = _setpoint(monitor, companion, guard, rx, request, t_s, flight)
            if sent is not None:
                for inbound in sim_codec.decode(sent, "mavguard"):
                    sim.handle(inbound)
        flight.states.append((t_s, *sim.vehicle.euler))
        outs = sim.step()
    return flight


def _setpoint(monitor, companion, guard, rx, request, t_s, flight) -> bytes | None:
    msg = companion.set_attitude_target_encode(int(t_s * 1000), 1, 1, 128, [1.0, 0.0, 0.0, 0.0], *request, 0.5)
    raw = msg.pack(companion)
    companion.seq = (companion.seq + 1) % 256
    (parsed,) = rx.parse_buffer(raw)
    decisions = [d for d in monitor.on_message(parsed, t_s, "offboard") if isinstance(d, Decision)]
    (d,) = decisions
    if d.action == "forward":
        flight.decisions.append((t_s, d, tuple(request)))
        return raw
    if d.action == "drop":
        flight.decisions.append((t_s, d, None))
        return None
    f = d.setpoint
    out = guard.set_attitude_target_encode(f["time_boot_ms"], f["target_system"], f["target_component"], f["type_mask"],
                                           f["q"], f["body_roll_rate"], f["body_pitch_rate"], f["body_yaw_rate"],
                                           f["thrust"])
    flight.decisions.append((t_s, d, (f["body_roll_rate"], f["body_pitch_rate"], f["body_yaw_rate"])))
    return out.pack(guard)
