"""MAVLink 2 bytes <-> the SI-unit messages of ``messages.py``, with pymavlink as codec only.

Raw units stay here: ``time_boot_ms`` (ms), RC channels (µs), battery (mV), load (permille).
RC channels are AETR: 1 roll, 2 pitch, 3 throttle, 4 yaw, ``1500 + 500 * stick`` for the
centred sticks (pitch stick back, nose up, is high PWM, as ArduPilot's default), ``1000 + 1000 *
throttle``; channels 5-8 sit at 1500, 9-18 are unused (UINT16_MAX).
"""

from __future__ import annotations

import struct
from typing import Any, Hashable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock import messages as m
from sitl_mock.modes import AUTOPILOT_ID, heartbeat_mode

MAV_TYPE_QUADROTOR = 2
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
_SENSORS = (1 | 2 | 4 | 1024 | 2048 | 32768 | 65536 | 2097152)  # gyro accel mag rate att motors rc ahrs
_GEOFENCE_HEALTHY = 1 << 20  # as ArduPilot: no fence breached (MAVProxy warns otherwise)
_CAPABILITIES = 2 | 8 | 128 | 8192  # PARAM_FLOAT, COMMAND_INT, SET_ATTITUDE_TARGET, MAVLINK2
_UNUSED_CHANNEL = 65535
_SET_ATTITUDE_TARGET_BASE_LEN = 39  # bytes before the thrust_body extension


def _ms(t_s: float) -> int:
    return int(round(t_s * 1000.0)) & 0xFFFFFFFF


def _pwm(stick: float, centre: int = 1500, half: int = 500) -> int:
    return int(round(centre + half * stick))


def _thrust_body(msg: Any) -> tuple[float, float, float]:
    """The thrust_body extension of SET_ATTITUDE_TARGET, read from the raw payload (the
    dialect may predate it); zeros when absent, as MAVLink 2 truncation implies."""
    if hasattr(msg, "thrust_body"):
        return tuple(float(v) for v in msg.thrust_body)  # type: ignore[return-value]
    buf = bytes(msg.get_msgbuf() or b"")
    if not buf or buf[0] != 253:
        return (0.0, 0.0, 0.0)
    payload = buf[10:10 + buf[1]]
    extension = payload[_SET_ATTITUDE_TARGET_BASE_LEN:_SET_ATTITUDE_TARGET_BASE_LEN + 12]
    return struct.unpack("<3f", extension.ljust(12, b"\0"))  # type: ignore[return-value]


def _fields(msg: Any) -> dict[str, Any]:
    fields = msg.to_dict()
    fields.pop("mavpackettype", None)
    return fields


class Codec:
    """Packs outgoing messages (one sequence counter per sender id) and parses incoming bytes
    (one parser per peer, so interleaved UDP senders cannot corrupt each other's frames)."""

    def __init__(self) -> None:
        self._senders: dict[tuple[int, int], Any] = {}
        self._parsers: dict[Hashable, Any] = {}
        self.bad_packets = 0

    # ---- encode -------------------------------------------------------------------------

    def encode(self, out: m.Outbound) -> bytes:
        key = (out.sysid, out.compid)
        mav = self._senders.get(key)
        if mav is None:
            mav = self._senders[key] = mavlink.MAVLink(None, srcSystem=out.sysid,
                                                       srcComponent=out.compid)
        buf = self._message(mav, out).pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return bytes(buf)

    def _message(self, mav: Any, out: m.Outbound) -> Any:
        if isinstance(out, m.Attitude):
            return mav.attitude_encode(_ms(out.t_s), out.roll_rad, out.pitch_rad, out.yaw_rad,
                                       out.p_rad_s, out.q_rad_s, out.r_rad_s)
        if isinstance(out, m.Heartbeat):
            base, custom = heartbeat_mode(out.autopilot, out.mode, out.armed)
            return mav.heartbeat_encode(MAV_TYPE_QUADROTOR, AUTOPILOT_ID[out.autopilot], base,
                                        custom, MAV_STATE_ACTIVE if out.armed else MAV_STATE_STANDBY)
        if isinstance(out, m.AttitudeTarget):
            mask = 0 if out.attitude_used else 128
            return mav.attitude_target_encode(_ms(out.t_s), mask, list(out.q), out.p_rad_s,
                                              out.q_rad_s, out.r_rad_s, out.thrust)
        if isinstance(out, m.RcChannels):
            chans = [_pwm(out.roll), _pwm(out.pitch), _pwm(out.throttle, 1000, 1000),
                     _pwm(out.yaw)] + [1500] * 4 + [_UNUSED_CHANNEL] * 10
            return mav.rc_channels_encode(_ms(out.t_s), 8, *chans, 255)
        if isinstance(out, m.SysStatus):
            return mav.sys_status_encode(_SENSORS, _SENSORS, _SENSORS | _GEOFENCE_HEALTHY,
                                         int(round(out.load_fraction * 1000)),
                                         int(round(out.battery_v * 1000)), -1, -1,
                                         0, 0, 0, 0, 0, 0)
        if isinstance(out, m.CommandAck):
            return mav.command_ack_encode(out.command, out.result, 0, 0, out.target_system,
                                          out.target_component)
        if isinstance(out, m.ParamValue):
            return mav.param_value_encode(out.name.encode("ascii"), out.value,
                                          mavlink.MAV_PARAM_TYPE_REAL32, out.count, out.index)
        if isinstance(out, m.AutopilotVersion):
            version = (1 << 24) | (14 << 16) | 255 if out.autopilot == "px4" else (4 << 24) | (5 << 16) | 255
            return mav.autopilot_version_encode(_CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8,
                                                [0] * 8, 0, 0, 0)
        if isinstance(out, m.MissionCount):
            return mav.mission_count_encode(out.target_system, out.target_component, 0,
                                            out.mission_type)
        raise TypeError(f"no MAVLink encoding for {type(out).__name__}")

    # ---- decode -------------------------------------------------------------------------

    def decode(self, data: bytes, peer: Hashable = None) -> list[m.Inbound]:
        """Parse bytes from ``peer``; bad frames are counted in ``bad_packets`` and skipped."""
        mav = self._parsers.get(peer)
        if mav is None:
            mav = self._parsers[peer] = mavlink.MAVLink(None)
            mav.robust_parsing = True
        try:
            parsed = mav.parse_buffer(data) or []
        except mavlink.MAVError:
            self.bad_packets += 1
            return []
        out = []
        for msg in parsed:
            inbound = self._inbound(msg)
            if inbound is None:
                self.bad_packets += 1
            else:
                out.append(inbound)
        return out

    def _inbound(self, msg: Any) -> m.Inbound | None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return None
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "SET_ATTITUDE_TARGET":
            return m.SetpointIn(*ids, msg.target_system, msg.target_component, msg.type_mask,
                                tuple(float(v) for v in msg.q), msg.body_roll_rate,  # type: ignore
                                msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust,
                                _thrust_body(msg), msg.time_boot_ms / 1000.0, _fields(msg))
        if kind == "COMMAND_LONG":
            return m.CommandIn(*ids, msg.target_system, msg.target_component, msg.command,
                               (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                msg.param6, msg.param7))
        if kind == "COMMAND_INT":
            return m.CommandIn(*ids, msg.target_system, msg.target_component, msg.command,
                               (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x),
                                float(msg.y), msg.z))
        if kind == "SET_MODE":
            return m.SetModeIn(*ids, msg.target_system, msg.base_mode, msg.custom_mode)
        if kind == "HEARTBEAT":
            return m.HeartbeatIn(*ids, msg.type, msg.autopilot)
        if kind == "PARAM_REQUEST_LIST":
            return m.ParamRequestIn(*ids, msg.target_system)
        if kind == "PARAM_REQUEST_READ":
            index = int(msg.param_index)
            return m.ParamRequestIn(*ids, msg.target_system, None if index >= 0 else msg.param_id,
                                    index)
        if kind == "PARAM_SET":
            return m.ParamSetIn(*ids, msg.target_system, msg.param_id, msg.param_value)
        if kind == "MISSION_REQUEST_LIST":
            return m.MissionRequestIn(*ids, msg.target_system, getattr(msg, "mission_type", 0))
        return m.OtherIn(*ids, kind)
