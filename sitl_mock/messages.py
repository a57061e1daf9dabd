"""The messages the simulation takes and returns, in SI units and without pymavlink.

``codec.py`` converts between these and MAVLink bytes; nothing else sees raw fields
(``time_boot_ms``, PWM microseconds, millivolts) except ``SetpointIn.fields``, which keeps
the received message verbatim for the ground-truth file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

Quaternion = tuple[float, float, float, float]  # w, x, y, z; body to NED


# ---- received ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Inbound:
    """Anything received; ``sysid``/``compid`` are the sender's."""

    sysid: int
    compid: int


@dataclass(frozen=True)
class SetpointIn(Inbound):
    """SET_ATTITUDE_TARGET. Rates in rad/s; ``thrust`` normalized; ``thrust_body`` FRD."""

    target_system: int
    target_component: int
    type_mask: int
    q: Quaternion
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float
    thrust: float
    thrust_body: tuple[float, float, float]
    sender_time_s: float
    fields: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class CommandIn(Inbound):
    """COMMAND_LONG (or COMMAND_INT, with ``params`` 5 and 6 as sent)."""

    target_system: int
    target_component: int
    command: int
    params: tuple[float, float, float, float, float, float, float]


@dataclass(frozen=True)
class SetModeIn(Inbound):
    """SET_MODE (deprecated by MAVLink, still sent by older ground stations)."""

    target_system: int
    base_mode: int
    custom_mode: int


@dataclass(frozen=True)
class HeartbeatIn(Inbound):
    """A HEARTBEAT of a ground station or companion."""

    mav_type: int
    autopilot: int


@dataclass(frozen=True)
class ParamRequestIn(Inbound):
    """PARAM_REQUEST_LIST (``name`` None, ``index`` -1), or PARAM_REQUEST_READ."""

    target_system: int
    name: str | None = None
    index: int = -1


@dataclass(frozen=True)
class ParamSetIn(Inbound):
    """PARAM_SET: parameters are read-only here; the reply repeats the current value."""

    target_system: int
    name: str
    value: float


@dataclass(frozen=True)
class MissionRequestIn(Inbound):
    """MISSION_REQUEST_LIST: answered with an empty mission."""

    target_system: int
    mission_type: int


@dataclass(frozen=True)
class OtherIn(Inbound):
    """Any other message: counted, otherwise ignored."""

    name: str


# ---- sent -------------------------------------------------------------------------------

@dataclass(frozen=True)
class Outbound:
    """Anything sent. ``t_s`` is the simulator time it was produced at."""

    t_s: float
    sysid: int
    compid: int


@dataclass(frozen=True)
class Heartbeat(Outbound):
    autopilot: str
    mode: str
    armed: bool


@dataclass(frozen=True)
class Attitude(Outbound):
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float


@dataclass(frozen=True)
class AttitudeTarget(Outbound):
    """What the vehicle is commanding: the rate loop's input and, if used, the attitude."""

    q: Quaternion
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float
    thrust: float
    attitude_used: bool


@dataclass(frozen=True)
class SysStatus(Outbound):
    battery_v: float
    load_fraction: float


@dataclass(frozen=True)
class RcChannels(Outbound):
    """Sticks: roll/pitch/yaw in [-1, 1], throttle in [0, 1]."""

    roll: float
    pitch: float
    yaw: float
    throttle: float


@dataclass(frozen=True)
class CommandAck(Outbound):
    command: int
    result: int
    target_system: int
    target_component: int


@dataclass(frozen=True)
class ParamValue(Outbound):
    name: str
    value: float
    index: int
    count: int


@dataclass(frozen=True)
class AutopilotVersion(Outbound):
    autopilot: str


@dataclass(frozen=True)
class MissionCount(Outbound):
    target_system: int
    target_component: int
    mission_type: int


# MAV_RESULT
RESULT_ACCEPTED = 0
RESULT_TEMPORARILY_REJECTED = 1
RESULT_DENIED = 2
RESULT_UNSUPPORTED = 3
RESULT_FAILED = 4

# MAV_CMD
CMD_DO_SET_MODE = 176
CMD_COMPONENT_ARM_DISARM = 400
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
CMD_REQUEST_MESSAGE = 512
CMD_SET_MESSAGE_INTERVAL = 511
MSG_ID_AUTOPILOT_VERSION = 148
