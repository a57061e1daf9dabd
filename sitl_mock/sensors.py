"""What the vehicle reports about itself: true state plus seeded noise and scheduled faults.

Pure: time comes in as a tick of the physics clock, randomness from the ``Generator`` given.
Every sample draws the same six standard normals whatever faults are active, so two runs with
the same seed differ only where a fault changes a sample (a test can compare them exactly).

Per sample, for each axis of each sensor (``gyro``: p, q, r; ``attitude``: roll, pitch, yaw):
``measured = true + bias + drift_rate (t - start_s) + sigma * factor * z``; a ``stuck`` axis
then holds the last value reported before the fault (or the fault's ``value``); during a
``dropout`` nothing is reported. Angles are wrapped into [-pi, pi).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl_mock.scenario import Fault, SensorConfig
from sitl_mock.vehicle import wrap_pi

_SENSOR_SLICE = {"attitude": 0, "gyro": 3}


@dataclass(frozen=True)
class Measurement:
    """One reported sample, as it goes out in ATTITUDE."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float

    def as_tuple(self) -> tuple[float, ...]:
        return (self.roll_rad, self.pitch_rad, self.yaw_rad,
                self.p_rad_s, self.q_rad_s, self.r_rad_s)


def first_tick(t_s: float, physics_rate_hz: int) -> int:
    """The first physics tick at or after ``t_s``."""
    return math.ceil(t_s * physics_rate_hz - 1e-9)


class FaultSchedule:
    """When each fault is active, on the physics tick clock, and when it starts and ends."""

    def __init__(self, faults: tuple[Fault, ...], physics_rate_hz: int) -> None:
        self.faults = faults
        self.spans = [(first_tick(f.start_s, physics_rate_hz),
                       None if f.end_s is None else first_tick(f.end_s, physics_rate_hz))
                      for f in faults]
        events = []
        for index, (start, end) in enumerate(self.spans):
            events.append((start, 1, index, "start"))
            if end is not None:
                events.append((end, 0, index, "end"))
        self._events = sorted(events)
        self._next = 0

    def active(self, index: int, tick: int) -> bool:
        start, end = self.spans[index]
        return start <= tick and (end is None or tick < end)

    def transitions(self, tick: int) -> list[tuple[int, str]]:
        """(fault index, ``start``/``end``) for events at or before ``tick`` not yet returned."""
        out = []
        while self._next < len(self._events) and self._events[self._next][0] <= tick:
            _, _, index, phase = self._events[self._next]
            out.append((index, phase))
            self._next += 1
        return out


class Sensors:
    """Gyro and attitude estimate with white noise and the scenario's sensor faults."""

    def __init__(self, config: SensorConfig, schedule: FaultSchedule, physics_rate_hz: int,
                 rng: np.random.Generator) -> None:
        self.config = config
        self.schedule = schedule
        self.physics_rate_hz = physics_rate_hz
        self.rng = rng
        self._last: list[float] | None = None
        self._held: dict[int, list[float]] = {}

    def dropout(self, tick: int) -> bool:
        return any(f.kind == "dropout" and self.schedule.active(i, tick)
                   for i, f in enumerate(self.schedule.faults))

    def sample(self, tick: int, euler: tuple[float, float, float],
               rates: tuple[float, float, float]) -> Measurement | None:
        """The sample at ``tick`` of the true ``euler`` angles and body ``rates``; None in a
        dropout."""
        z = self.rng.standard_normal(6)
        t_s = tick / self.physics_rate_hz
        sigma = [self.config.attitude_noise_rad] * 3 + [self.config.gyro_noise_rad_s] * 3
        offset = [0.0] * 6
        stuck: list[tuple[int, Fault, int]] = []
        for index, fault in enumerate(self.schedule.faults):
            if fault.kind in ("dropout", "spoof", "gain", "motor"):  # not sensor faults
                continue
            if not self.schedule.active(index, tick):
                self._held.pop(index, None)
                continue
            base = _SENSOR_SLICE[fault.sensor]
            for axis in fault.axes:
                k = base + axis
                if fault.kind == "noise":
                    sigma[k] *= fault.factor
                elif fault.kind == "bias":
                    offset[k] += fault.value[axis]  # type: ignore[index]
                elif fault.kind == "drift":
                    offset[k] += fault.rate[axis] * (t_s - fault.start_s)
                else:
                    stuck.append((index, fault, k))
        true = list(euler) + list(rates)
        values = [true[k] + offset[k] + sigma[k] * float(z[k]) for k in range(6)]
        for index, fault, k in stuck:
            held = self._held.setdefault(index, list(self._last or values))
            if fault.value is not None:
                held[k] = fault.value[k - _SENSOR_SLICE[fault.sensor]]
            values[k] = held[k]
        values[:3] = [wrap_pi(a) for a in values[:3]]
        if self.dropout(tick):
            return None
        self._last = values
        return Measurement(*values)
