"""Scenarios: typed, validated configuration of a simulated flight, loaded from YAML.

Every key is optional; a missing key takes the default shown in the dataclass.
An invalid or unknown key raises ``ScenarioError`` naming the key and what is allowed.
The example files in ``config/scenarios/`` comment every key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sitl_mock.errors import ScenarioError
from sitl_mock.modes import mode_names, offboard_mode

AUTOPILOTS = ("px4", "ardupilot")
FAULT_KINDS = ("noise", "bias", "drift", "stuck", "dropout", "spoof", "gain", "motor")
VEHICLE_FAULTS = ("gain", "motor")
SENSOR_NAMES = ("gyro", "attitude")
AXIS_NAMES = ("roll", "pitch", "yaw")
SPOOF_FIELDS = ("roll_rad", "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s")


@dataclass(frozen=True)
class VehicleConfig:
    """The airframe, its controllers and its identity on the link."""

    autopilot: str = "px4"
    sysid: int = 1
    compid: int = 1
    physics_rate_hz: int = 1000
    rate_time_constant_s: tuple[float, float, float] = (0.05, 0.05, 0.1)
    rate_limit_rad_s: float | None = None
    attitude_gain_1_s: float = 4.0
    attitude_rate_limit_rad_s: float = 2.0
    max_tilt_rad: float = 0.6
    acro_rate_rad_s: tuple[float, float, float] = (3.5, 3.5, 2.0)
    stabilized_yaw_rate_rad_s: float = 2.0
    offboard_timeout_s: float = 1.0
    initial_mode: str = ""
    initial_attitude_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    battery_v: float = 16.0

    def __post_init__(self) -> None:
        if not self.initial_mode:  # the flavour's first mode: STABILIZED or STABILIZE
            object.__setattr__(self, "initial_mode", mode_names(self.autopilot)[0])


@dataclass(frozen=True)
class TelemetryConfig:
    """Stream rates of what the vehicle sends (HEARTBEAT is always 1 Hz)."""

    attitude_rate_hz: float = 100.0
    attitude_target_rate_hz: float = 25.0
    rc_channels_rate_hz: float = 10.0
    sys_status_rate_hz: float = 1.0


@dataclass(frozen=True)
class SensorConfig:
    """Standard deviations of the nominal white noise on every sample."""

    gyro_noise_rad_s: float = 0.005
    attitude_noise_rad: float = 0.002


@dataclass(frozen=True)
class Fault:
    """One scheduled fault, active on samples with ``start_s <= t_s < end_s``."""

    kind: str
    start_s: float
    end_s: float | None = None
    sensor: str = "gyro"
    axes: tuple[int, ...] = (0, 1, 2)
    factor: float = 1.0
    value: tuple[float, float, float] | None = None
    rate: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sysid: int = 0
    compid: int = 1
    rate_hz: float = 10.0
    values: tuple[float, ...] = (0.0,) * 6
    heartbeat: bool = True


@dataclass(frozen=True)
class StickKeyframe:
    """Pilot sticks at ``t_s``: roll/pitch/yaw in [-1, 1], throttle in [0, 1]."""

    t_s: float
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    throttle: float = 0.0


@dataclass(frozen=True)
class PilotConfig:
    """The scripted pilot: keyframes held (``step``) or interpolated (``linear``)."""

    interpolation: str = "step"
    keyframes: tuple[StickKeyframe, ...] = ()


@dataclass(frozen=True)
class SetpointSegment:
    """SET_ATTITUDE_TARGET sent by the script at ``rate_hz`` for ``start_s <= t < end_s``."""

    start_s: float
    end_s: float
    p_rad_s: float = 0.0
    q_rad_s: float = 0.0
    r_rad_s: float = 0.0
    thrust: float = 0.5
    type_mask: int = 128
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class OffboardScript:
    """A scripted offboard companion: setpoints, and arming and a mode change at given times."""

    sender_sysid: int = 255
    sender_compid: int = 190
    rate_hz: float = 50.0
    arm_s: float | None = None
    mode_s: float | None = None
    mode: str = ""  # "" = the autopilot's offboard mode (OFFBOARD or GUIDED)
    disarm_s: float | None = None
    segments: tuple[SetpointSegment, ...] = ()


@dataclass(frozen=True)
class Scenario:
    """Everything that defines a run besides the connection."""

    name: str = "default"
    seed: int = 0
    duration_s: float | None = None
    truth: str | None = None
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    faults: tuple[Fault, ...] = ()
    pilot: PilotConfig = field(default_factory=PilotConfig)
    offboard: OffboardScript | None = None


class _Section:
    """Reads one mapping of the YAML tree, remembering its path for error messages."""

    def __init__(self, data: Any, path: str, source: str) -> None:
        self.path, self.source = path, source
        if data is None:
            data = {}
        if not isinstance(data, dict):
            self.fail("", f"must be a mapping, got {type(data).__name__}")
        self.data = data

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def fail(self, name: str, problem: str) -> None:
        raise ScenarioError(self.key(name) if name else (self.path or "<top>"), problem, self.source)

    def check_keys(self, allowed: tuple[str, ...]) -> None:
        for name in self.data:
            if name not in allowed:
                self.fail(str(name), "unknown key; allowed: " + ", ".join(allowed))

    def number(self, name: str, default: float | None, lo: float, hi: float,
               *, integer: bool = False, optional: bool = False) -> Any:
        value = self.data.get(name, default)
        if value is None and optional:
            return None
        kind = "an integer" if integer else "a number"
        allowed = f"must be {kind} in [{lo:g}, {hi:g}]" + (" or null" if optional else "")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(name, f"{allowed}, got {value!r}")
        if integer and not float(value).is_integer():
            self.fail(name, f"{allowed}, got {value!r}")
        if not (math.isfinite(value) and lo <= value <= hi):
            self.fail(name, f"{allowed}, got {value!r}")
        return int(value) if integer else float(value)

    def triple(self, name: str, default: tuple[float, float, float] | None, lo: float, hi: float,
               *, optional: bool = False) -> Any:
        value = self.data.get(name, default)
        if value is None and optional:
            return None
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value] * 3
        if not isinstance(value, (list, tuple)) or len(value) != 3:
            self.fail(name, f"must be a number or a list of 3 numbers (roll, pitch, yaw) in "
                            f"[{lo:g}, {hi:g}], got {value!r}")
        inner = _Section({str(i): v for i, v in enumerate(value)}, self.key(name), self.source)
        return tuple(inner.number(str(i), None, lo, hi) for i in range(3))

    def choice(self, name: str, default: str, allowed: tuple[str, ...]) -> str:
        value = self.data.get(name, default)
        if value not in allowed:
            self.fail(name, f"must be one of {', '.join(allowed)}, got {value!r}")
        return str(value)

    def text(self, name: str, default: str | None) -> Any:
        value = self.data.get(name, default)
        if value is not None and not isinstance(value, str):
            self.fail(name, f"must be a string, got {value!r}")
        return value

    def flag(self, name: str, default: bool) -> bool:
        value = self.data.get(name, default)
        if not isinstance(value, bool):
            self.fail(name, f"must be true or false, got {value!r}")
        return value

    def items(self, name: str) -> list[_Section]:
        value = self.data.get(name, [])
        if value is None:
            value = []
        if not isinstance(value, list):
            self.fail(name, f"must be a list, got {type(value).__name__}")
        return [_Section(item, f"{self.key(name)}[{i}]", self.source) for i, item in enumerate(value)]

    def section(self, name: str) -> _Section:
        return _Section(self.data.get(name), self.key(name), self.source)


def _vehicle(s: _Section) -> VehicleConfig:
    s.check_keys(tuple(VehicleConfig.__dataclass_fields__))
    autopilot = s.choice("autopilot", "px4", AUTOPILOTS)
    modes = mode_names(autopilot)
    return VehicleConfig(
        autopilot=autopilot,
        sysid=s.number("sysid", 1, 1, 255, integer=True),
        compid=s.number("compid", 1, 1, 255, integer=True),
        physics_rate_hz=s.number("physics_rate_hz", 1000, 100, 5000, integer=True),
        rate_time_constant_s=s.triple("rate_time_constant_s", (0.05, 0.05, 0.1), 0.001, 5.0),
        rate_limit_rad_s=s.number("rate_limit_rad_s", None, 0.1, 100.0, optional=True),
        attitude_gain_1_s=s.number("attitude_gain_1_s", 4.0, 0.1, 50.0),
        attitude_rate_limit_rad_s=s.number("attitude_rate_limit_rad_s", 2.0, 0.1, 20.0),
        max_tilt_rad=s.number("max_tilt_rad", 0.6, 0.05, 1.5),
        acro_rate_rad_s=s.triple("acro_rate_rad_s", (3.5, 3.5, 2.0), 0.1, 30.0),
        stabilized_yaw_rate_rad_s=s.number("stabilized_yaw_rate_rad_s", 2.0, 0.1, 10.0),
        offboard_timeout_s=s.number("offboard_timeout_s", 1.0, 0.05, 30.0),
        initial_mode=s.choice("initial_mode", modes[0], modes),
        initial_attitude_rad=s.triple("initial_attitude_rad", (0.0, 0.0, 0.0), -math.pi, math.pi),
        battery_v=s.number("battery_v", 16.0, 0.0, 60.0),
    )


def _telemetry(s: _Section, physics_rate_hz: int) -> TelemetryConfig:
    s.check_keys(tuple(TelemetryConfig.__dataclass_fields__))
    top = min(250.0, float(physics_rate_hz))
    return TelemetryConfig(
        attitude_rate_hz=s.number("attitude_rate_hz", 100.0, 50.0, top),
        attitude_target_rate_hz=s.number("attitude_target_rate_hz", 25.0, 0.0, top),
        rc_channels_rate_hz=s.number("rc_channels_rate_hz", 10.0, 0.0, top),
        sys_status_rate_hz=s.number("sys_status_rate_hz", 1.0, 0.0, 50.0),
    )


def _sensors(s: _Section) -> SensorConfig:
    s.check_keys(tuple(SensorConfig.__dataclass_fields__))
    return SensorConfig(
        gyro_noise_rad_s=s.number("gyro_noise_rad_s", 0.005, 0.0, 10.0),
        attitude_noise_rad=s.number("attitude_noise_rad", 0.002, 0.0, 10.0),
    )


_FAULT_KEYS = {
    "noise": ("sensor", "axes", "factor"),
    "bias": ("sensor", "axes", "value"),
    "drift": ("sensor", "axes", "rate"),
    "stuck": ("sensor", "axes", "value"),
    "dropout": (),
    "spoof": ("sysid", "compid", "rate_hz", "values", "heartbeat"),
    "gain": ("axes", "factor"),
    "motor": ("value",),
}


def _fault(s: _Section, sensors: SensorConfig, vehicle: VehicleConfig) -> Fault:
    kind = s.choice("kind", "", FAULT_KINDS)
    s.check_keys(("kind", "start_s", "end_s") + _FAULT_KEYS[kind])
    start_s = s.number("start_s", None, 0.0, 1e6)
    end_s = s.number("end_s", None, 0.0, 1e6, optional=True)
    if end_s is not None and end_s <= start_s:
        s.fail("end_s", f"must be after start_s ({start_s:g}) or null, got {end_s:g}")
    common: dict[str, Any] = {"kind": kind, "start_s": start_s, "end_s": end_s}
    if kind in ("noise", "bias", "drift", "stuck", "gain"):
        if kind != "gain":
            common["sensor"] = s.choice("sensor", "gyro", SENSOR_NAMES)
        axes = s.data.get("axes", list(AXIS_NAMES))
        if (not isinstance(axes, list) or not axes or any(a not in AXIS_NAMES for a in axes)
                or len(set(axes)) != len(axes)):
            s.fail("axes", f"must be a non-empty list of distinct names from "
                           f"{', '.join(AXIS_NAMES)}, got {axes!r}")
        common["axes"] = tuple(AXIS_NAMES.index(a) for a in axes)
    if kind == "noise":
        common["factor"] = s.number("factor", None, 0.0, 1e4)
        base = sensors.gyro_noise_rad_s if common["sensor"] == "gyro" else sensors.attitude_noise_rad
        if base == 0.0:
            s.fail("factor", f"multiplies the nominal {common['sensor']} noise, which is 0 in "
                             "sensors; give that a positive standard deviation")
    elif kind == "gain":
        common["factor"] = s.number("factor", None, 0.01, 100.0)
    elif kind == "motor":
        common["value"] = s.triple("value", None, -1000.0, 1000.0)
    elif kind == "bias":
        common["value"] = s.triple("value", None, -100.0, 100.0)
    elif kind == "drift":
        common["rate"] = s.triple("rate", None, -100.0, 100.0)
    elif kind == "stuck":
        common["value"] = s.triple("value", None, -100.0, 100.0, optional=True)
    elif kind == "spoof":
        sysid = s.number("sysid", None, 1, 255, integer=True)
        compid = s.number("compid", 1, 0, 255, integer=True)
        if (sysid, compid) == (vehicle.sysid, vehicle.compid):
            s.fail("sysid", "a spoofer needs a sysid/compid other than the vehicle's "
                            f"({vehicle.sysid}/{vehicle.compid})")
        values = s.section("values")
        values.check_keys(SPOOF_FIELDS)
        common.update(
            sysid=sysid, compid=compid,
            rate_hz=s.number("rate_hz", 10.0, 0.1, 250.0),
            values=tuple(values.number(f, 0.0, -100.0, 100.0) for f in SPOOF_FIELDS),
            heartbeat=s.flag("heartbeat", True),
        )
    return Fault(**common)


def _pilot(s: _Section) -> PilotConfig:
    s.check_keys(("interpolation", "keyframes"))
    frames = []
    for item in s.items("keyframes"):
        item.check_keys(tuple(StickKeyframe.__dataclass_fields__))
        frame = StickKeyframe(
            t_s=item.number("t_s", None, 0.0, 1e6),
            roll=item.number("roll", 0.0, -1.0, 1.0),
            pitch=item.number("pitch", 0.0, -1.0, 1.0),
            yaw=item.number("yaw", 0.0, -1.0, 1.0),
            throttle=item.number("throttle", 0.0, 0.0, 1.0),
        )
        if frames and frame.t_s <= frames[-1].t_s:
            item.fail("t_s", f"keyframes must be in increasing time; {frame.t_s:g} follows "
                             f"{frames[-1].t_s:g}")
        frames.append(frame)
    return PilotConfig(interpolation=s.choice("interpolation", "step", ("step", "linear")),
                       keyframes=tuple(frames))


def _offboard(s: _Section, vehicle: VehicleConfig) -> OffboardScript:
    s.check_keys(tuple(OffboardScript.__dataclass_fields__))
    segments = []
    for item in s.items("segments"):
        item.check_keys(tuple(SetpointSegment.__dataclass_fields__))
        start_s = item.number("start_s", None, 0.0, 1e6)
        end_s = item.number("end_s", None, 0.0, 1e6)
        if end_s <= start_s:
            item.fail("end_s", f"must be after start_s ({start_s:g}), got {end_s:g}")
        segments.append(SetpointSegment(
            start_s=start_s, end_s=end_s,
            p_rad_s=item.number("p_rad_s", 0.0, -100.0, 100.0),
            q_rad_s=item.number("q_rad_s", 0.0, -100.0, 100.0),
            r_rad_s=item.number("r_rad_s", 0.0, -100.0, 100.0),
            thrust=item.number("thrust", 0.5, -1.0, 1.0),
            type_mask=item.number("type_mask", 128, 0, 255, integer=True),
            roll_rad=item.number("roll_rad", 0.0, -math.pi, math.pi),
            pitch_rad=item.number("pitch_rad", 0.0, -math.pi / 2, math.pi / 2),
            yaw_rad=item.number("yaw_rad", 0.0, -math.pi, math.pi),
        ))
    modes = mode_names(vehicle.autopilot)
    default_mode = offboard_mode(vehicle.autopilot)
    return OffboardScript(
        sender_sysid=s.number("sender_sysid", 255, 1, 255, integer=True),
        sender_compid=s.number("sender_compid", 190, 0, 255, integer=True),
        rate_hz=s.number("rate_hz", 50.0, 0.1, 1000.0),
        arm_s=s.number("arm_s", None, 0.0, 1e6, optional=True),
        mode_s=s.number("mode_s", None, 0.0, 1e6, optional=True),
        mode=s.choice("mode", default_mode, modes),
        disarm_s=s.number("disarm_s", None, 0.0, 1e6, optional=True),
        segments=tuple(segments),
    )


def scenario_from_dict(data: Any, source: str = "<dict>") -> Scenario:
    """Validate a parsed YAML tree and build the ``Scenario``; raises ``ScenarioError``."""
    top = _Section(data, "", source)
    top.check_keys(tuple(Scenario.__dataclass_fields__))
    vehicle = _vehicle(top.section("vehicle"))
    sensors = _sensors(top.section("sensors"))
    offboard = top.section("offboard") if top.data.get("offboard") is not None else None
    return Scenario(
        name=top.text("name", "default") or "default",
        seed=top.number("seed", 0, 0, 2**63 - 1, integer=True),
        duration_s=top.number("duration_s", None, 0.001, 1e6, optional=True),
        truth=top.text("truth", None),
        vehicle=vehicle,
        telemetry=_telemetry(top.section("telemetry"), vehicle.physics_rate_hz),
        sensors=sensors,
        faults=tuple(_fault(item, sensors, vehicle) for item in top.items("faults")),
        pilot=_pilot(top.section("pilot")),
        offboard=_offboard(offboard, vehicle) if offboard is not None else None,
    )


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML file; raises ``ScenarioError``."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError("<file>", f"cannot read: {exc.strerror or exc}", source) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "<yaml>"
        raise ScenarioError(where, f"not valid YAML ({getattr(exc, 'problem', exc)})",
                            source) from None
    return scenario_from_dict(data, source)
