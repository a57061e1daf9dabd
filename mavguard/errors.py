"""Named exceptions. Each carries what went wrong as attributes and a message that says what to
change. Only the command line turns them into exit codes."""

from __future__ import annotations


class MavguardError(Exception):
    """Base class of every error mavguard raises on purpose."""


class ConfigError(MavguardError, ValueError):
    """A configuration value is missing or outside what is allowed.

    ``key`` is the dotted path of the offending key (``filter.sigma_alpha``), ``allowed`` says
    what would be accepted.
    """

    def __init__(self, key: str, problem: str, allowed: str | None = None, source: str | None = None):
        self.key = key
        self.problem = problem
        self.allowed = allowed
        self.source = source
        where = f"{source}: " if source else ""
        hint = f" (allowed: {allowed})" if allowed else ""
        super().__init__(f"{where}{key}: {problem}{hint}")


class SingularAttitudeError(MavguardError, ValueError):
    """Euler rates are undefined at pitch = ±90°; the body-to-Euler map divides by cos(theta)."""

    def __init__(self, theta_rad: float, margin_rad: float):
        self.theta_rad = float(theta_rad)
        self.margin_rad = float(margin_rad)
        super().__init__(
            f"pitch {theta_rad:.6f} rad is within {margin_rad:g} rad of ±pi/2, where Euler rates are "
            "undefined (gimbal lock); use body rates or a quaternion there"
        )


class SimulatorError(MavguardError, RuntimeError):
    """A simulation run failed: it crashed, hung past its timeout or returned something unusable.

    ``inputs`` is the input it was asked to run, so the failing case can be reproduced.
    """

    def __init__(self, message: str, inputs=None, tolerance: float | None = None):
        self.inputs = None if inputs is None else [float(v) for v in inputs]
        self.tolerance = tolerance
        detail = ""
        if self.inputs is not None:
            detail = f" [input a={self.inputs}" + (f", eps={tolerance:g}" if tolerance is not None else "") + "]"
        super().__init__(message + detail)


class ModelFileError(MavguardError, ValueError):
    """A model file cannot be used: wrong format version, truncated, tampered with, or it does not
    match the configuration it is being used with."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


class LinkError(MavguardError, OSError):
    """A MAVLink connection string is malformed or the link cannot be opened."""

    def __init__(self, conn: str, problem: str):
        self.conn = conn
        self.problem = problem
        super().__init__(f"{conn!r}: {problem}")


class LogError(MavguardError, ValueError):
    """A flight log cannot be read at all."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")
