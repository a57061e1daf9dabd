"""Flight modes of the two autopilot flavours and how HEARTBEAT / DO_SET_MODE encode them.

Pure tables and functions (no pymavlink): the numbers are MAVLink's and the autopilots'.

- PX4 (``MAV_AUTOPILOT_PX4`` = 12): ``custom_mode = main_mode << 16 | sub_mode << 24``;
  main modes MANUAL = 1, ACRO = 5, OFFBOARD = 6, STABILIZED = 7 (``px4_custom_mode.h``).
  DO_SET_MODE carries ``param1`` = base mode with CUSTOM_MODE_ENABLED, ``param2`` = main mode,
  ``param3`` = sub mode (what MAVSDK, QGroundControl and pymavlink's ``set_mode_px4`` send).
- ArduPilot copter (``MAV_AUTOPILOT_ARDUPILOTMEGA`` = 3): ``custom_mode`` is the mode number,
  STABILIZE = 0, ACRO = 1, GUIDED = 4; DO_SET_MODE ``param2`` is that number.

Each mode maps to one of three behaviours of the vehicle: ``offboard`` (follow
SET_ATTITUDE_TARGET), ``stabilized`` (sticks are angles) and ``acro`` (sticks are rates).
"""

from __future__ import annotations

AUTOPILOT_ID = {"px4": 12, "ardupilot": 3}

MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MODE_FLAG_GUIDED_ENABLED = 8
MODE_FLAG_STABILIZE_ENABLED = 16
MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MODE_FLAG_SAFETY_ARMED = 128

# name -> (custom main mode or mode number, behaviour)
_PX4 = {"MANUAL": (1, "stabilized"), "ACRO": (5, "acro"), "OFFBOARD": (6, "offboard"),
        "STABILIZED": (7, "stabilized")}
_ARDUPILOT = {"STABILIZE": (0, "stabilized"), "ACRO": (1, "acro"), "GUIDED": (4, "offboard")}
_TABLES = {"px4": _PX4, "ardupilot": _ARDUPILOT}


def mode_names(autopilot: str) -> tuple[str, ...]:
    """Mode names this flavour accepts; the first is the default initial mode."""
    return ("STABILIZED", "ACRO", "OFFBOARD", "MANUAL") if autopilot == "px4" else (
        "STABILIZE", "ACRO", "GUIDED")


def offboard_mode(autopilot: str) -> str:
    """The mode in which the vehicle follows SET_ATTITUDE_TARGET."""
    return "OFFBOARD" if autopilot == "px4" else "GUIDED"


def behaviour(autopilot: str, mode: str) -> str:
    """``offboard``, ``stabilized`` or ``acro``."""
    return _TABLES[autopilot][mode][1]


def heartbeat_mode(autopilot: str, mode: str, armed: bool) -> tuple[int, int]:
    """``(base_mode, custom_mode)`` for a HEARTBEAT, as the real autopilot fills them."""
    number, kind = _TABLES[autopilot][mode]
    base = MODE_FLAG_CUSTOM_MODE_ENABLED | (MODE_FLAG_SAFETY_ARMED if armed else 0)
    if autopilot == "px4":
        if kind == "offboard":
            base |= MODE_FLAG_GUIDED_ENABLED | MODE_FLAG_STABILIZE_ENABLED
        else:
            base |= MODE_FLAG_MANUAL_INPUT_ENABLED
            base |= MODE_FLAG_STABILIZE_ENABLED if kind == "stabilized" else 0
        return base, number << 16
    # ArduCopter: STABILIZE_ENABLED and MANUAL_INPUT_ENABLED always, GUIDED_ENABLED in GUIDED.
    base |= MODE_FLAG_STABILIZE_ENABLED | MODE_FLAG_MANUAL_INPUT_ENABLED
    base |= MODE_FLAG_GUIDED_ENABLED if kind == "offboard" else 0
    return base, number


def custom_mode_number(autopilot: str, mode: str) -> int:
    """The ``custom_mode`` field of HEARTBEAT for ``mode``."""
    return heartbeat_mode(autopilot, mode, False)[1]


def mode_from_command(autopilot: str, param1: float, param2: float, param3: float) -> str | None:
    """The mode a MAV_CMD_DO_SET_MODE asks for, or None if it names none we fly."""
    if not int(param1) & MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    main, sub = int(param2), int(param3)
    for name, (number, _) in _TABLES[autopilot].items():
        if number == main and (autopilot != "px4" or sub == 0):
            return name
    return None


def mode_from_set_mode(autopilot: str, base_mode: int, custom_mode: int) -> str | None:
    """The mode a SET_MODE message asks for (PX4 packs main/sub mode into ``custom_mode``)."""
    if autopilot == "px4":
        return mode_from_command(autopilot, base_mode, (custom_mode >> 16) & 0xFF,
                                 (custom_mode >> 24) & 0xFF)
    return mode_from_command(autopilot, base_mode, custom_mode, 0)
