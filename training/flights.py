"""Closed-loop lockstep flights of sitl_mock through the Monitor, for the detection bench and tests.

`fly` runs a `sitl_mock.Simulation` tick by tick in this process: every message the vehicle sends
is packed and parsed as MAVLink (pymavlink, as the daemon sees it) and given to the `Monitor` at
the simulator's time; an offboard companion (`Requests`) sends SET_ATTITUDE_TARGET at
``rate_hz`` through the Monitor, and the vehicle flies what the Monitor lets through (the
request forwarded, or its replacement or fallback), as behind ``mavguard run``. Only the clock
differs from the daemon: the simulator's, so the outcome is exact and does not depend on load.

`hard_requests`: an aggressive offboard controller over the whole trained box: uniform requests
up to and beyond the box's rates (some replaced, some outside the box and so a fallback), held
0.25 s then 0.25 s of zero; steps; sine sweeps; climbs to the box's angle edge and holds there.
A levelling term keeps the attitude in play. `acro_pilot`: stick keyframes for ACRO (steps,
sweeps, a full roll flip, a full pitch loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

OFFBOARD = (255, 190)


@dataclass
class Flight:
    """What one flight gave: every Alarm, the Monitor, the ground truth's records."""

    monitor: object
    alarms: list = field(default_factory=list)
    truth: list = field(default_factory=list)
    decisions: dict = field(default_factory=dict)
    t_s: float = 0.0
    """The simulator's clock when the flight ended (s)."""

    def critical(self, after_s: float = -math.inf) -> list:
        from mavguard.statustext import CRITICAL

        return [a for a in self.alarms if a.severity <= CRITICAL and a.t_s >= after_s]

    def fault_starts(self) -> list[dict]:
        return [r for r in self.truth if r["kind"] == "fault" and r["phase"] == "start"]


class Requests:
    """Offboard body-rate requests as a function of time and the measured attitude."""

    def __init__(self, segments: list[tuple[float, float, str, tuple]], level_gain_1_s: float = 2.0):
        self.segments = sorted(segments)
        self._starts = [s[0] for s in self.segments]
        self.level_gain_1_s = level_gain_1_s

    def __call__(self, t_s: float, angles_rad) -> tuple[float, float, float] | None:
        import bisect

        i = bisect.bisect_right(self._starts, t_s) - 1
        if i < 0 or t_s >= self.segments[i][1]:
            return None
        t0, t1, kind, params = self.segments[i]
        level = np.zeros(3)
        if angles_rad is not None and kind != "edge":
            level[:2] = -self.level_gain_1_s * np.asarray(angles_rad[:2], float)
        if kind == "hold":
            rates = np.array(params)
        elif kind == "sweep":  # axis, amplitude, f0, f1: a linear chirp
            axis, amp, f0, f1 = params
            u = (t_s - t0) / (t1 - t0)
            phase = 2 * math.pi * (f0 * (t_s - t0) + 0.5 * (f1 - f0) * u * (t_s - t0))
            rates = np.zeros(3)
            rates[int(axis)] = amp * math.sin(phase)
        elif kind == "edge":  # axis, rate: towards the box's angle edge, then held there (zero rate)
            axis, rate = params
            rates = np.zeros(3)
            rates[int(axis)] = rate if t_s - t0 < 0.5 * (t1 - t0) else 0.0
        else:
            raise ValueError(kind)
        return tuple(float(v) for v in rates + level)


def hard_requests(duration_s: float, seed: int, box_rate_rad_s: float = 4.0, start_s: float = 1.0) -> Requests:
    """The aggressive companion of the module docstring, seeded."""
    rng = np.random.default_rng(seed)
    segs: list[tuple[float, float, str, tuple]] = []
    t = start_s
    while t < duration_s:
        pick = rng.uniform()
        if pick < 0.55:  # uniform requests over (and a little beyond) the box, 0.25 s on, 0.25 s off
            for _ in range(8):
                hi = 1.25 * box_rate_rad_s if rng.uniform() < 0.15 else box_rate_rad_s
                segs.append((t, t + 0.25, "hold", tuple(rng.uniform(-hi, hi, 3))))
                segs.append((t + 0.25, t + 0.5, "hold", (0.0, 0.0, 0.0)))
                t += 0.5
        elif pick < 0.7:  # steps on one axis
            axis = int(rng.integers(3))
            v = np.zeros(3)
            v[axis] = rng.choice([-1, 1]) * rng.uniform(2.0, 3.5)
            segs.append((t, t + 0.6, "hold", tuple(v)))
            segs.append((t + 0.6, t + 1.2, "hold", tuple(-v)))
            segs.append((t + 1.2, t + 2.0, "hold", (0.0, 0.0, 0.0)))
            t += 2.0
        elif pick < 0.85:  # a sweep
            d = 6.0
            segs.append((t, t + d, "sweep", (int(rng.integers(3)), rng.uniform(1.5, 3.0), 0.2, 3.0)))
            t += d
        else:  # out to the box's angle edge and held there, then back
            axis = int(rng.integers(2))
            sign = rng.choice([-1, 1])
            segs.append((t, t + 2.0, "edge", (axis, sign * 1.5)))
            segs.append((t + 2.0, t + 3.0, "hold", (0.0, 0.0, 0.0)))
            t += 3.0
    return Requests([s for s in segs if s[0] < duration_s])


def acro_pilot(duration_s: float, seed: int) -> list[dict]:
    """Stick keyframes (step interpolation) for ACRO: steps, sweeps, a full roll flip and a full
    pitch loop (full stick = 3.5 rad/s: 1.8 s is one turn), each followed by levelling sticks."""
    rng = np.random.default_rng(seed)
    frames = [{"t_s": 0.0, "throttle": 0.5}]
    t = 1.0
    n = 0
    while t < duration_s - 3.0:
        kind = n % 4
        n += 1
        if kind == 0:  # random stick steps
            for _ in range(6):
                r, p, y = rng.uniform(-0.8, 0.8, 3)
                frames.append({"t_s": t, "roll": r, "pitch": p, "yaw": y, "throttle": 0.5})
                frames.append({"t_s": t + 0.3, "throttle": 0.5})
                t += 0.6
        elif kind == 1:  # a full roll flip
            frames.append({"t_s": t, "roll": 1.0, "throttle": 0.5})
            frames.append({"t_s": t + 2 * math.pi / 3.5, "throttle": 0.5})
            t += 2.5
        elif kind == 2:  # a full pitch loop
            frames.append({"t_s": t, "pitch": 1.0, "throttle": 0.5})
            frames.append({"t_s": t + 2 * math.pi / 3.5, "throttle": 0.5})
            t += 2.5
        else:  # a stepped sweep on roll
            for k in range(20):
                frames.append({"t_s": t + 0.1 * k, "roll": 0.6 * math.sin(2 * math.pi * 1.5 * 0.1 * k), "throttle": 0.5})
            frames.append({"t_s": t + 2.0, "throttle": 0.5})
            t += 2.5
    return frames


def _setpoint_message(rates, t_s, sysid):
    return {"mavpackettype": "SET_ATTITUDE_TARGET", "src_system": OFFBOARD[0], "src_component": OFFBOARD[1],
            "time_boot_ms": int(round(t_s * 1000)) % (1 << 32), "target_system": sysid, "target_component": 1,
            "type_mask": 128, "q": [1.0, 0.0, 0.0, 0.0], "body_roll_rate": rates[0], "body_pitch_rate": rates[1],
            "body_yaw_rate": rates[2], "thrust": 0.5, "thrust_body": [0.0, 0.0, 0.0]}


def fly(scenario, model, settings=None, seed: int | None = None, requests: Requests | None = None,
        rate_hz: float = 50.0, watch=None) -> Flight:
    """One closed-loop flight (module docstring); ``scenario`` a `sitl_mock.scenario.Scenario`;
    ``watch(monitor)`` is called once before the first tick (`training.quiet_flight` hooks its detectors)."""
    from pymavlink.dialects.v20 import common as mavlink

    from mavguard.monitor import Alarm, Decision, Monitor, MonitorSettings
    from sitl_mock import messages as m
    from sitl_mock.codec import Codec
    from sitl_mock.simulation import Simulation

    truth: list[dict] = []
    sim = Simulation(scenario, seed, record=truth.append)
    monitor = Monitor(model, settings or MonitorSettings())
    flight = Flight(monitor, truth=truth)
    if watch is not None:
        watch(monitor)
    codec, parser = Codec(), mavlink.MAVLink(None)
    parser.robust_parsing = True
    every = max(1, round(sim.physics_rate_hz / rate_hz))
    end_tick = round((scenario.duration_s or 60.0) * sim.physics_rate_hz)
    outs = sim.start()
    counts = flight.decisions
    while True:
        t_s = sim.t_s
        for out in outs:
            for msg in parser.parse_buffer(codec.encode(out)) or []:
                flight.alarms += [a for a in monitor.on_message(msg, t_s, "vehicle") if isinstance(a, Alarm)]
        if requests is not None and sim.tick % every == 0:
            state = monitor.state
            rates = requests(t_s, None if state is None else state.angles_rad)
            if rates is not None:
                sent = None
                msg = _setpoint_message(rates, t_s, sim.sysid)
                for item in monitor.on_message(msg, t_s, "offboard"):
                    if isinstance(item, Alarm):
                        flight.alarms.append(item)
                    elif isinstance(item, Decision):
                        counts[item.action] = counts.get(item.action, 0) + 1
                        if item.action == "forward":
                            sent = msg
                        elif item.action in ("replace", "fallback") and item.setpoint is not None:
                            sent = dict(msg, **item.setpoint)
                if sent is not None:
                    q = tuple(float(v) for v in sent["q"])
                    sim.handle(m.SetpointIn(OFFBOARD[0], OFFBOARD[1], sim.sysid, 1, int(sent["type_mask"]), q,
                                            float(sent["body_roll_rate"]), float(sent["body_pitch_rate"]),
                                            float(sent["body_yaw_rate"]), float(sent.get("thrust", 0.5)),
                                            (0.0, 0.0, -0.5), t_s, {}), "link")
        if sim.tick >= end_tick:
            break
        outs = sim.step()
        flight.alarms += [a for a in monitor.tick(sim.t_s) if isinstance(a, Alarm)]
    flight.alarms += [a for a in monitor.flush() if isinstance(a, Alarm)]
    flight.t_s = sim.t_s
    sim.finish("duration")
    return flight


def offboard_scenario(duration_s: float, seed: int = 1, attitude_rate_hz: float = 100.0, faults=(), **vehicle):
    """A PX4 vehicle armed at 0.5 s and in OFFBOARD from 0.8 s (the companion's stream starts at
    ``hard_requests``' ``start_s``... or earlier), with ``faults`` (`sitl_mock.scenario.Fault`s)."""
    from sitl_mock.scenario import OffboardScript, Scenario, TelemetryConfig, VehicleConfig

    return Scenario(name="offboard", seed=seed, duration_s=duration_s,
                    vehicle=replace(VehicleConfig(autopilot="px4", offboard_timeout_s=1.0), **vehicle),
                    telemetry=TelemetryConfig(attitude_rate_hz=attitude_rate_hz),
                    faults=tuple(faults), offboard=OffboardScript(arm_s=0.5, mode_s=1.2, mode="OFFBOARD"))


def acro_scenario(duration_s: float, seed: int = 1, attitude_rate_hz: float = 100.0, faults=(), rc_rate_hz: float = 50.0):
    """A PX4 vehicle in ACRO from the start, armed at 0.5 s, flown by `acro_pilot`'s sticks."""
    from sitl_mock.scenario import OffboardScript, PilotConfig, Scenario, StickKeyframe, TelemetryConfig, VehicleConfig

    frames = tuple(StickKeyframe(**f) for f in acro_pilot(duration_s, seed))
    return Scenario(name="acro", seed=seed, duration_s=duration_s,
                    vehicle=VehicleConfig(autopilot="px4", initial_mode="ACRO"),
                    telemetry=TelemetryConfig(attitude_rate_hz=attitude_rate_hz, rc_channels_rate_hz=rc_rate_hz),
                    faults=tuple(faults), pilot=PilotConfig(interpolation="step", keyframes=frames),
                    offboard=OffboardScript(arm_s=0.5))
