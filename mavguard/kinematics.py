"""Euler angles and rates ↔ body rates (ZYX / yaw-pitch-roll convention, paper Section VII).

    p = phi_dot - psi_dot sin(theta)
    q = theta_dot cos(phi) + psi_dot cos(theta) sin(phi)
    r = -theta_dot sin(phi) + psi_dot cos(theta) cos(phi)

The inverse divides by cos(theta): it is singular at theta = ±pi/2, and we say so rather than
return infinities. Every function broadcasts over arrays.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import SingularAttitudeError

#: How close to ±pi/2 the pitch may come before the Euler-rate map is refused (rad, ~0.06°).
GIMBAL_MARGIN_RAD = 1e-3


def _scalars(*values) -> bool:
    """All plain numbers (``np.float64`` is a ``float``): the daemon's per-message case, done with
    ``math`` at a tenth of numpy's cost for 0-d arrays."""
    for v in values:  # a loop, not all() over a generator: this runs several times per setpoint
        if not isinstance(v, (float, int)):
            return False
    return True


def euler_rates_to_body(phi, theta, phi_dot, theta_dot, psi_dot):
    """Body rates ``(p, q, r)`` in rad/s from roll, pitch (rad) and the Euler rates (rad/s)."""
    if _scalars(phi, theta, phi_dot, theta_dot, psi_dot):
        sphi, cphi, sth, cth = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
        return (phi_dot - psi_dot * sth, theta_dot * cphi + psi_dot * cth * sphi,
                -theta_dot * sphi + psi_dot * cth * cphi)
    phi, theta = np.asarray(phi, float), np.asarray(theta, float)
    sphi, cphi = np.sin(phi), np.cos(phi)
    sth, cth = np.sin(theta), np.cos(theta)
    p = phi_dot - psi_dot * sth
    q = theta_dot * cphi + psi_dot * cth * sphi
    r = -theta_dot * sphi + psi_dot * cth * cphi
    return p, q, r


def body_to_euler_rates(phi, theta, p, q, r, margin_rad: float = GIMBAL_MARGIN_RAD):
    """Euler rates ``(phi_dot, theta_dot, psi_dot)`` from roll, pitch (rad) and body rates (rad/s).

    Raises ``SingularAttitudeError`` if any pitch is within ``margin_rad`` of ±pi/2.
    """
    if _scalars(phi, theta, p, q, r):
        cth = math.cos(theta)
        if abs(cth) < math.sin(margin_rad):
            raise SingularAttitudeError(float(theta), margin_rad)
        sphi, cphi = math.sin(phi), math.cos(phi)
        s_over_c = sphi * q + cphi * r
        return p + s_over_c * math.tan(theta), q * cphi - r * sphi, s_over_c / cth
    phi, theta = np.asarray(phi, float), np.asarray(theta, float)
    cth = np.cos(theta)
    bad = np.abs(cth) < np.sin(margin_rad)
    if np.any(bad):
        raise SingularAttitudeError(float(np.asarray(theta)[bad].flat[0]) if theta.ndim else float(theta), margin_rad)
    sphi, cphi = np.sin(phi), np.cos(phi)
    s_over_c = sphi * q + cphi * r  # = psi_dot cos(theta)
    phi_dot = p + s_over_c * np.tan(theta)
    theta_dot = q * cphi - r * sphi
    psi_dot = s_over_c / cth
    return phi_dot, theta_dot, psi_dot


def wrap_pi(angle_rad):
    """Wrap angles to [-pi, pi)."""
    w = (np.asarray(angle_rad, float) + np.pi) % (2.0 * np.pi) - np.pi
    return w - 2.0 * np.pi * (w >= np.pi)  # just below -pi, the modulo rounds up to 2 pi: keep [-pi, pi)


def wrap_pi_float(a: float) -> float:
    """`wrap_pi` of one float, by the same operations (a fraction of the cost of a 0-d array)."""
    w = (a + math.pi) % (2.0 * math.pi) - math.pi
    return w - 2.0 * math.pi if w >= math.pi else w
