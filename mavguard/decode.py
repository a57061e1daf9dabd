"""Decoding: MAVLink messages in, records in SI units with the unit in every name out, and back.

Every raw unit and bit of the messages the Monitor reads ends here: ``time_boot_ms`` (integer
ms), PWM µs of the RC channels, the ``base_mode`` armed bit, ``type_mask``'s ignore bits. A
message is anything with ``get_type()`` and attributes (pymavlink's) or a dict with
``mavpackettype``, ``src_system``, ``src_component`` and the fields. Pure: no pymavlink here.
The way back is here too: a replacement or fallback SET_ATTITUDE_TARGET as the fields to pack.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .config import RcConfig

MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_SAFETY_ARMED = 128
IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_YAW_RATE = 1, 2, 4
IGNORE_RATES = IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE
USE_THRUST_BODY, IGNORE_THROTTLE, IGNORE_ATTITUDE = 32, 64, 128
SETPOINT_FIELDS = ("time_boot_ms", "target_system", "target_component", "type_mask", "q",
                   "body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust", "thrust_body")
RC_UNUSED_US = (0, 65535)
"""``chanN_raw`` of a channel that is not there."""


def message_type(msg) -> str:
    return msg["mavpackettype"] if isinstance(msg, dict) else msg.get_type()


def source(msg) -> tuple[int, int]:
    """``(sysid, compid)`` of the sender."""
    if isinstance(msg, dict):
        return int(msg.get("src_system", 0)), int(msg.get("src_component", 0))
    return msg.get_srcSystem(), msg.get_srcComponent()


def _get(msg, name, default=None):
    if isinstance(msg, dict):
        return msg.get(name, default)
    return getattr(msg, name, default)


def finite(values) -> bool:
    """Every value is a finite number (``None`` or a string is not)."""
    try:
        return all(map(math.isfinite, values))
    except TypeError:
        return False


def finite_number(value) -> float | None:
    """``value`` as a float if it is a finite number, else None."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class Heartbeat:
    sender: tuple[int, int]
    autopilot: int
    mav_type: int
    custom_mode: int
    armed: bool
    """``base_mode``'s MAV_MODE_FLAG_SAFETY_ARMED."""

    @property
    def from_autopilot(self) -> bool:
        """Sent by a flight controller (not a ground station or companion: MAV_AUTOPILOT_INVALID)."""
        return self.autopilot != MAV_AUTOPILOT_INVALID


def decode_heartbeat(msg) -> Heartbeat:
    return Heartbeat(source(msg), int(_get(msg, "autopilot", MAV_AUTOPILOT_INVALID)), int(_get(msg, "type", 0)),
                     int(_get(msg, "custom_mode", 0)), bool(int(_get(msg, "base_mode", 0)) & MAV_MODE_FLAG_SAFETY_ARMED))


@dataclass(slots=True)  # not frozen: a frozen __init__ costs ~1 us more, on the ATTITUDE's path
class Attitude:
    """One ATTITUDE sample: received at ``t_s`` (our clock), sent at ``vehicle_t_s`` (the vehicle's
    time since boot); ``dt_s`` since the previous sample on the vehicle's clock (None for the first)."""

    t_s: float
    vehicle_t_s: float
    dt_s: float | None
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float

    @property
    def angles_rad(self) -> tuple[float, float, float]:
        return self.roll_rad, self.pitch_rad, self.yaw_rad

    @property
    def body_rates_rad_s(self) -> tuple[float, float, float]:
        return self.p_rad_s, self.q_rad_s, self.r_rad_s


MAX_ANGLE_RAD = 3.2
"""ATTITUDE's angles are within +-pi (a little more for rounding)."""
MAX_RATE_RAD_S = 40.0
"""Beyond any gyro's range (2000 deg/s is 34.9 rad/s): such a rate is a broken sample."""


class AttitudeDecoder:
    """ATTITUDE messages of one vehicle, in order: keeps the previous ``time_boot_ms`` for ``dt_s``."""

    def __init__(self):
        self.last_boot_ms: int | None = None

    def decode(self, msg, t_s: float) -> Attitude | None:
        """The sample, or None if an angle or rate is not a finite number or not one a vehicle can
        report (an angle beyond ``MAX_ANGLE_RAD``, a rate beyond ``MAX_RATE_RAD_S``); the clock is
        then left as it was."""
        values = [_get(msg, k) for k in ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")]
        if not finite(values) or max(map(abs, values[:3])) > MAX_ANGLE_RAD or max(map(abs, values[3:])) > MAX_RATE_RAD_S:
            return None
        ms = int(_get(msg, "time_boot_ms", 0) or 0)
        # from the integer milliseconds: a fixed telemetry rate gives one dt, not a spread of float round-offs
        dt_s = None if self.last_boot_ms is None else (ms - self.last_boot_ms) / 1000.0
        self.last_boot_ms = ms
        return Attitude(t_s, ms / 1000.0, dt_s, *(float(v) for v in values))


@dataclass(frozen=True)
class Sticks:
    """RC_CHANNELS as stick deflections in [-1, 1] (0 within the deadband of the centre)."""

    roll: float
    pitch: float
    yaw: float


def _deflection(pwm_us: float, rc: RcConfig) -> float:
    delta = float(pwm_us) - rc.pwm_mid_us
    if abs(delta) <= rc.deadband_us:
        return 0.0
    if delta > 0:
        return min(1.0, (delta - rc.deadband_us) / max(1.0, rc.pwm_max_us - rc.pwm_mid_us - rc.deadband_us))
    return max(-1.0, (delta + rc.deadband_us) / max(1.0, rc.pwm_mid_us - rc.pwm_min_us - rc.deadband_us))


def decode_sticks(msg, rc: RcConfig) -> Sticks | None:
    """The roll, pitch and yaw channels' PWM (µs) as deflections; None if one of them is not there."""
    out = []
    for ch in (rc.roll_channel, rc.pitch_channel, rc.yaw_channel):
        pwm_us = _get(msg, f"chan{ch}_raw")
        if pwm_us is None or pwm_us in RC_UNUSED_US:
            return None
        out.append(_deflection(pwm_us, rc))
    return Sticks(*out)


@dataclass(slots=True)  # not frozen: a frozen __init__ costs ~1 us more, on the setpoint's path
class Setpoint:
    """One SET_ATTITUDE_TARGET. ``requested_rad_s`` are the body rates as sent (possibly not
    numbers); ``ignored`` the rates ``type_mask`` tells the vehicle to ignore; ``fields`` the
    message's fields (``thrust_body`` zeros when absent), to send again or edit."""

    t_s: float
    sender: tuple[int, int]
    requested_rad_s: tuple
    ignored: tuple[bool, bool, bool]
    finite: bool
    """Thrust, quaternion, thrust_body and the three rates are all finite numbers."""
    fields: dict

    @property
    def attitude_only(self) -> bool:
        """All three rates ignored: a quaternion setpoint, nothing for the filter to check."""
        return all(self.ignored)

    @property
    def body_rates_rad_s(self) -> list[float]:
        """The body rates the vehicle would fly (an ignored one is zero); needs ``finite``."""
        return [0.0 if ign else float(v) for v, ign in zip(self.requested_rad_s, self.ignored)]

    @property
    def thrust(self) -> float | None:
        """The thrust if it is a finite number."""
        return finite_number(self.fields.get("thrust"))


def decode_setpoint(msg, t_s: float) -> Setpoint:
    if isinstance(msg, dict):  # `_get` inlined: one of these per offboard setpoint
        fields = {k: msg.get(k) for k in SETPOINT_FIELDS}
    else:
        fields = {k: getattr(msg, k, None) for k in SETPOINT_FIELDS}
    if fields["thrust_body"] is None:
        fields["thrust_body"] = [0.0, 0.0, 0.0]
    mask = int(fields["type_mask"] or 0)
    rates = (fields["body_roll_rate"], fields["body_pitch_rate"], fields["body_yaw_rate"])
    ignored = (bool(mask & IGNORE_ROLL_RATE), bool(mask & IGNORE_PITCH_RATE), bool(mask & IGNORE_YAW_RATE))
    numbers = [fields["thrust"], *list(fields["q"] or []), *list(fields["thrust_body"]), *rates]
    return Setpoint(t_s, source(msg), rates, ignored, finite(numbers), fields)


def replaced_fields(setpoint: Setpoint, body_rates_rad_s) -> dict:
    """The setpoint's fields with these body rates, all three commanded."""
    out = dict(setpoint.fields)
    mask = int(out["type_mask"] or 0)
    out.update(type_mask=mask & ~IGNORE_RATES, body_roll_rate=body_rates_rad_s[0], body_pitch_rate=body_rates_rad_s[1],
               body_yaw_rate=body_rates_rad_s[2])
    return out


def fallback_fields(fields: dict, level: bool, yaw_rad: float, thrust: float) -> dict:
    """Zero body rates under the request's target ids and ``thrust``; ``level`` also asks for a level
    attitude at ``yaw_rad``, else the attitude is ignored. The thrust-vector bits and a finite
    ``thrust_body`` are kept."""
    mask = int(fields.get("type_mask") or 0) & (USE_THRUST_BODY | IGNORE_THROTTLE)
    body = fields.get("thrust_body") or [0.0, 0.0, 0.0]
    if not finite(body):
        body, mask = [0.0, 0.0, 0.0], mask & ~USE_THRUST_BODY
    if level:
        q = [math.cos(yaw_rad / 2.0), 0.0, 0.0, math.sin(yaw_rad / 2.0)]
    else:
        q, mask = [1.0, 0.0, 0.0, 0.0], mask | IGNORE_ATTITUDE
    ms = fields.get("time_boot_ms")
    return {"time_boot_ms": int(ms) if isinstance(ms, (int, float)) and math.isfinite(ms) else 0,
            "target_system": int(fields.get("target_system") or 0), "target_component": int(fields.get("target_component") or 0),
            "type_mask": mask, "q": q, "body_roll_rate": 0.0, "body_pitch_rate": 0.0, "body_yaw_rate": 0.0,
            "thrust": float(thrust), "thrust_body": [float(v) for v in body]}
