"""The quadrotor's attitude: kinematics, a first-order rate loop, an attitude controller, modes.

Pure: no clock, no sockets, no randomness. ``Vehicle.step(dt_s, t_s, sticks)`` advances the
true state by ``dt_s``; everything else changes it only through ``arm``, ``set_mode`` and
``apply_setpoint``.

Model
- Attitude is a unit quaternion (w, x, y, z), body (FRD) to NED, integrated exactly for
  rates held over a step: ``q <- q * exp(omega dt / 2)``. Its Euler angles (ZYX) obey
  ``phi_dot = p + (q sin phi + r cos phi) tan theta``, ``theta_dot = q cos phi - r sin phi``,
  ``psi_dot = (q sin phi + r cos phi) / cos theta`` (``body_to_euler_rates``).
- Each body rate follows its command through a first-order lag with its own time constant:
  ``rate <- rate + (cmd - rate) (1 - exp(-dt / tau))``, exact for a command held over the step,
  so after ``n tau`` a step response has covered ``1 - exp(-n)`` of the way.
- The attitude controller (levelling, STABILIZED, attitude setpoints) is proportional on
  Euler-angle errors, limited, and mapped to body rates by ``euler_to_body_rates``.
- Sensor faults do not touch this state: they corrupt what is reported, not the vehicle.

Setpoints follow PX4's handling of SET_ATTITUDE_TARGET (``mavlink_receiver.cpp`` and
``MulticopterRateControl``): with ``type_mask`` bit 128 (ignore attitude) set, the body rates
not ignored by bits 1/2/4 are the rate command, and an ignored or non-finite axis is replaced by
the current rate (so that axis holds what it has); with bit 128 clear the quaternion is an
attitude setpoint; bit 64 ignores throttle (the previous thrust is kept), bit 32 takes the
thrust from ``thrust_body`` (collective = ``-thrust_body[2]``). A setpoint that ignores attitude
and all three rates is refused, as PX4 publishes nothing for it. In the offboard mode
(PX4 OFFBOARD, ArduPilot GUIDED), when no setpoint has been accepted for
``offboard_timeout_s``, the vehicle levels: roll and pitch to zero, yaw held. It stays in the
offboard mode and follows setpoints again as soon as they resume (PX4 would have switched to a
failsafe mode by then; the ground truth's ``control`` records show both transitions).
Disarmed, the vehicle settles level as if on the ground.
"""

from __future__ import annotations

import math

from sitl_mock.messages import (RESULT_ACCEPTED, RESULT_DENIED, RESULT_TEMPORARILY_REJECTED,
                                Quaternion, SetpointIn)
from sitl_mock.modes import behaviour, mode_names
from sitl_mock.scenario import VehicleConfig

MASK_IGNORE_ROLL_RATE = 1
MASK_IGNORE_PITCH_RATE = 2
MASK_IGNORE_YAW_RATE = 4
MASK_USE_THRUST_BODY = 32
MASK_IGNORE_THROTTLE = 64
MASK_IGNORE_ATTITUDE = 128
_GIMBAL_COS = 1e-6


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    wrapped = (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
    return wrapped - 2.0 * math.pi if wrapped >= math.pi else wrapped  # % can round up to 2 pi


def quat_multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quaternion:
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def euler_from_quat(q: Quaternion) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad, ZYX; pitch in [-pi/2, pi/2]."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def body_to_euler_rates(roll_rad: float, pitch_rad: float, p_rad_s: float, q_rad_s: float,
                        r_rad_s: float) -> tuple[float, float, float]:
    """Euler rates from body rates; ValueError at gimbal lock (|cos pitch| < 1e-6)."""
    cos_t = math.cos(pitch_rad)
    if abs(cos_t) < _GIMBAL_COS:
        raise ValueError(f"Euler rates are undefined at pitch {pitch_rad:.6f} rad (gimbal lock)")
    s_phi, c_phi = math.sin(roll_rad), math.cos(roll_rad)
    lateral = q_rad_s * s_phi + r_rad_s * c_phi
    return (p_rad_s + lateral * math.tan(pitch_rad), q_rad_s * c_phi - r_rad_s * s_phi,
            lateral / cos_t)


def euler_to_body_rates(roll_rad: float, pitch_rad: float, roll_dot: float, pitch_dot: float,
                        yaw_dot: float) -> tuple[float, float, float]:
    """Body rates (p, q, r) from Euler rates; defined everywhere."""
    s_phi, c_phi = math.sin(roll_rad), math.cos(roll_rad)
    s_t, c_t = math.sin(pitch_rad), math.cos(pitch_rad)
    return (roll_dot - yaw_dot * s_t, pitch_dot * c_phi + yaw_dot * c_t * s_phi,
            -pitch_dot * s_phi + yaw_dot * c_t * c_phi)


def _finite(x: float) -> bool:
    return math.isfinite(x)


def _clip(x: float, limit: float) -> float:
    return max(-limit, min(limit, x))


class Vehicle:
    """True attitude and rates of the quadrotor, its mode, arming and controllers."""

    def __init__(self, config: VehicleConfig) -> None:
        self.config = config
        self.q: Quaternion = quat_from_euler(*config.initial_attitude_rad)
        self.rates: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.armed = False
        self.mode = config.initial_mode
        #: what the rate loop tracks now, and the collective thrust in [0, 1]
        self.cmd: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.thrust = 0.0
        #: desired attitude when the attitude controller runs, else None
        self.target_q: Quaternion | None = quat_from_euler(0.0, 0.0, config.initial_attitude_rad[2])
        #: disarmed | offboard | offboard_timeout | stabilized | acro
        self.control = "disarmed"
        self._sp_t_s: float | None = None
        self._sp_rates: tuple[float | None, float | None, float | None] = (None, None, None)
        self._sp_q: Quaternion | None = None
        self._sp_thrust = 0.0
        self._alpha_dt: float | None = None
        self._alpha = (0.0, 0.0, 0.0)

    # ---- what the outside can do ------------------------------------------------------

    @property
    def euler(self) -> tuple[float, float, float]:
        return euler_from_quat(self.q)

    def arm(self, armed: bool) -> tuple[int, str]:
        """Arm or disarm; returns (MAV_RESULT, reason). Always accepted."""
        self.armed = armed
        return RESULT_ACCEPTED, "armed" if armed else "disarmed"

    def set_mode(self, mode: str | None, t_s: float) -> tuple[int, str]:
        """Change mode; returns (MAV_RESULT, reason).

        PX4 refuses OFFBOARD unless setpoints are already streaming; ArduPilot enters GUIDED
        at once and levels until the first setpoint.
        """
        if mode is None or mode not in mode_names(self.config.autopilot):
            return RESULT_DENIED, "unknown mode for this autopilot"
        if (behaviour(self.config.autopilot, mode) == "offboard" and self.config.autopilot == "px4"
                and not self._setpoint_fresh(t_s)):
            return RESULT_TEMPORARILY_REJECTED, "no offboard setpoint stream"
        self.mode = mode
        return RESULT_ACCEPTED, "mode " + mode

    def apply_setpoint(self, sp: SetpointIn, t_s: float) -> tuple[bool, str]:
        """Take a SET_ATTITUDE_TARGET as the offboard setpoint; returns (accepted, reason)."""
        mask = sp.type_mask
        if not mask & MASK_IGNORE_ATTITUDE:
            norm = math.sqrt(sum(c * c for c in sp.q)) if all(map(_finite, sp.q)) else 0.0
            if not 0.5 < norm < 1.5:
                return False, "invalid attitude quaternion"
            self._sp_q = tuple(c / norm for c in sp.q)  # type: ignore[assignment]
            self._sp_rates = (None, None, None)
            reason = "attitude"
        elif mask & 7 == 7:
            return False, "type_mask ignores attitude and all body rates"
        else:
            self._sp_q = None
            self._sp_rates = tuple(  # type: ignore[assignment]
                None if mask & bit or not _finite(v) else v
                for bit, v in ((MASK_IGNORE_ROLL_RATE, sp.p_rad_s),
                               (MASK_IGNORE_PITCH_RATE, sp.q_rad_s),
                               (MASK_IGNORE_YAW_RATE, sp.r_rad_s)))
            reason = "body rates"
        if not mask & MASK_IGNORE_THROTTLE:
            thrust = -sp.thrust_body[2] if mask & MASK_USE_THRUST_BODY else sp.thrust
            if _finite(thrust):
                self._sp_thrust = max(0.0, min(1.0, thrust))
        self._sp_t_s = t_s
        return True, reason

    # ---- the physics ------------------------------------------------------------------

    def step(self, dt_s: float, t_s: float, sticks: tuple[float, float, float, float]) -> None:
        """Advance by ``dt_s``; ``t_s`` is the time at the start of the step (for timeouts);
        ``sticks`` = (roll, pitch, yaw, throttle) of the pilot."""
        cfg = self.config
        roll, pitch, yaw = self.euler
        kind = behaviour(cfg.autopilot, self.mode)
        target: tuple[float, float, float | None] | None = None
        yaw_rate = 0.0
        if not self.armed:
            self.control, target, thrust = "disarmed", (0.0, 0.0, None), 0.0
        elif kind == "offboard":
            thrust = self._sp_thrust
            if not self._setpoint_fresh(t_s):
                self.control, target = "offboard_timeout", (0.0, 0.0, None)
            elif self._sp_q is not None:
                self.control, target = "offboard", euler_from_quat(self._sp_q)
            else:
                self.control = "offboard"
                self.cmd = tuple(  # type: ignore[assignment]
                    now if sp is None else sp for sp, now in zip(self._sp_rates, self.rates))
        elif kind == "stabilized":
            self.control, thrust = "stabilized", sticks[3]
            target = (sticks[0] * cfg.max_tilt_rad, sticks[1] * cfg.max_tilt_rad, None)
            yaw_rate = sticks[2] * cfg.stabilized_yaw_rate_rad_s
        else:
            self.control, thrust = "acro", sticks[3]
            self.cmd = tuple(s * m for s, m in zip(sticks[:3], cfg.acro_rate_rad_s))  # type: ignore
        self.thrust = thrust
        if target is None:
            self.target_q = None
        else:
            self.cmd = self._attitude_law(roll, pitch, yaw, target, yaw_rate)
            self.target_q = quat_from_euler(target[0], target[1],
                                            yaw if target[2] is None else target[2])
        if cfg.rate_limit_rad_s is not None:
            self.cmd = tuple(_clip(c, cfg.rate_limit_rad_s) for c in self.cmd)  # type: ignore
        self.integrate(dt_s)

    def _setpoint_fresh(self, t_s: float) -> bool:
        return self._sp_t_s is not None and t_s - self._sp_t_s <= self.config.offboard_timeout_s

    def _attitude_law(self, roll: float, pitch: float, yaw: float,
                      target: tuple[float, float, float | None],
                      yaw_rate: float) -> tuple[float, float, float]:
        gain, limit = self.config.attitude_gain_1_s, self.config.attitude_rate_limit_rad_s
        roll_dot = _clip(gain * wrap_pi(target[0] - roll), limit)
        pitch_dot = _clip(gain * (target[1] - pitch), limit)
        yaw_dot = yaw_rate if target[2] is None else _clip(gain * wrap_pi(target[2] - yaw), limit)
        return euler_to_body_rates(roll, pitch, roll_dot, pitch_dot, yaw_dot)

    def integrate(self, dt_s: float) -> None:
        """Advance the rate loop (first order towards ``cmd``) and the attitude quaternion by ``dt_s``."""
        if dt_s != self._alpha_dt:
            self._alpha = tuple(-math.expm1(-dt_s / tau)  # type: ignore[assignment]
                                for tau in self.config.rate_time_constant_s)
            self._alpha_dt = dt_s
        self.rates = tuple(w + (c - w) * a  # type: ignore[assignment]
                           for w, c, a in zip(self.rates, self.cmd, self._alpha))
        p, q, r = self.rates
        norm = math.sqrt(p * p + q * q + r * r)
        if norm > 0.0:
            half = 0.5 * norm * dt_s
            s = math.sin(half) / norm
            w, x, y, z = quat_multiply(self.q, (math.cos(half), p * s, q * s, r * s))
            n = math.sqrt(w * w + x * x + y * y + z * z)
            self.q = (w / n, x / n, y / n, z / n)
