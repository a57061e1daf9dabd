"""One simulated flight on a tick clock: vehicle, sensors, pilot, script, telemetry schedule.

``Simulation`` is pure in the sense of the design: it holds no clock and no socket. Time is
its tick counter (``t_s = tick / physics_rate_hz``); ``start()`` emits what is due at tick 0,
``step()`` advances one tick and returns the messages due then, ``handle(msg)`` takes a decoded
message at the current tick and returns the replies. Randomness comes only from
``numpy.random.default_rng(seed)``. The real-time server and the lockstep runner both drive
this object, so the same inputs at the same ticks give the same bytes.

Order within a tick ``k -> k + 1``: the vehicle integrates over the step with the commands in
force at ``k``; then faults starting or ending at ``k + 1`` are recorded, telemetry due at
``k + 1`` is sampled and returned, and scripted inputs due at ``k + 1`` are applied. Messages
from the link are handled after the telemetry of the tick they arrive in.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from sitl_mock import messages as m
from sitl_mock.modes import (behaviour, custom_mode_number, mode_from_command, mode_from_set_mode,
                             offboard_mode)
from sitl_mock.pilot import Pilot
from sitl_mock.scenario import AXIS_NAMES, VEHICLE_FAULTS, Fault, Scenario, SetpointSegment
from sitl_mock.sensors import FaultSchedule, Measurement, Sensors, first_tick
from sitl_mock.truth import SCHEMA_VERSION
from sitl_mock.vehicle import Vehicle, body_to_euler_rates, quat_from_euler

Record = Callable[[dict[str, Any]], None]
_COMMAND_NAMES = {m.CMD_DO_SET_MODE: "DO_SET_MODE", m.CMD_COMPONENT_ARM_DISARM: "COMPONENT_ARM_DISARM",
                  m.CMD_REQUEST_AUTOPILOT_CAPABILITIES: "REQUEST_AUTOPILOT_CAPABILITIES",
                  m.CMD_REQUEST_MESSAGE: "REQUEST_MESSAGE",
                  m.CMD_SET_MESSAGE_INTERVAL: "SET_MESSAGE_INTERVAL", 11: "SET_MODE"}


class Stream:
    """A message stream at ``rate_hz``: the n-th is due at tick ``first + ceil(n * f / rate)``."""

    def __init__(self, rate_hz: float, physics_rate_hz: int, first: int = 0) -> None:
        self.rate_hz, self.physics_rate_hz, self.first = rate_hz, physics_rate_hz, first
        self.n = 0
        self.next_tick = first if rate_hz > 0 else None

    def due(self, tick: int) -> bool:
        if self.next_tick is None or tick < self.next_tick:
            return False
        self.n += 1
        self.next_tick = self.first + math.ceil(self.n * self.physics_rate_hz / self.rate_hz - 1e-9)
        return True


def _fault_params(index: int, fault: Fault) -> dict[str, Any]:
    params: dict[str, Any] = {"index": index, "fault": fault.kind, "start_s": fault.start_s,
                              "end_s": fault.end_s}
    if fault.kind == "gain":
        params.update(axes=[AXIS_NAMES[a] for a in fault.axes], factor=fault.factor)
    elif fault.kind == "motor":
        params.update(value=list(fault.value))  # type: ignore[arg-type]
    elif fault.kind in ("noise", "bias", "drift", "stuck"):
        params.update(sensor=fault.sensor, axes=[AXIS_NAMES[a] for a in fault.axes])
        params.update({"noise": {"factor": fault.factor}, "bias": {"value": fault.value},
                       "drift": {"rate": fault.rate}, "stuck": {"value": fault.value}}[fault.kind])
    elif fault.kind == "spoof":
        params.update(sysid=fault.sysid, compid=fault.compid, rate_hz=fault.rate_hz,
                      values=list(fault.values), heartbeat=fault.heartbeat)
    return params


def _six(values: tuple[float, ...]) -> dict[str, float]:
    return dict(zip(("roll_rad", "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s"), values))


class Simulation:
    """The mocked quadrotor of one scenario and seed; see the module docstring."""

    def __init__(self, scenario: Scenario, seed: int | None = None, record: Record | None = None,
                 lockstep: bool = True) -> None:
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        self.lockstep = lockstep
        self._record = record or (lambda _r: None)
        v, tel = scenario.vehicle, scenario.telemetry
        self.sysid, self.compid = v.sysid, v.compid
        self.physics_rate_hz = v.physics_rate_hz
        self.dt_s = 1.0 / v.physics_rate_hz
        self.vehicle = Vehicle(v)
        self.schedule = FaultSchedule(scenario.faults, v.physics_rate_hz)
        self.sensors = Sensors(scenario.sensors, self.schedule, v.physics_rate_hz,
                               np.random.default_rng(self.seed))
        self.pilot = Pilot(scenario.pilot)
        self.tick = 0
        self.counts: dict[str, int] = {"sent": 0, "received": 0}
        self._streams = {name: Stream(rate, v.physics_rate_hz) for name, rate in (
            ("heartbeat", 1.0), ("attitude", tel.attitude_rate_hz),
            ("attitude_target", tel.attitude_target_rate_hz),
            ("rc_channels", tel.rc_channels_rate_hz), ("sys_status", tel.sys_status_rate_hz))}
        self._spoofers = [(i, f, Stream(f.rate_hz, v.physics_rate_hz, self.schedule.spans[i][0]),
                           Stream(1.0 if f.heartbeat else 0.0, v.physics_rate_hz,
                                  self.schedule.spans[i][0]))
                          for i, f in enumerate(scenario.faults) if f.kind == "spoof"]
        script = scenario.offboard
        self._script_stream = Stream(script.rate_hz, v.physics_rate_hz) if script else None
        self._peers: set[tuple[int, int]] = set()
        self._last_control = self.vehicle.control
        self._vehicle_faults = [(i, f) for i, f in enumerate(scenario.faults) if f.kind in VEHICLE_FAULTS]

    def _apply_vehicle_faults(self) -> None:
        """The vehicle faults active at this tick, onto the vehicle (``loop_gain``, ``disturbance_rad_s2``)."""
        gain, dist = [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]
        for i, f in self._vehicle_faults:
            if not self.schedule.active(i, self.tick):
                continue
            if f.kind == "gain":
                for axis in f.axes:
                    gain[axis] *= f.factor
            else:
                dist = [d + v for d, v in zip(dist, f.value)]  # type: ignore[arg-type]
        self.vehicle.loop_gain, self.vehicle.disturbance_rad_s2 = tuple(gain), tuple(dist)  # type: ignore[assignment]

    @property
    def t_s(self) -> float:
        return self.tick / self.physics_rate_hz

    # ---- the clock ----------------------------------------------------------------------

    def start(self) -> list[m.Outbound]:
        """Record the start and return what is due at tick 0."""
        s, v = self.scenario, self.scenario.vehicle
        self._record({"kind": "start", "t_s": 0.0, "schema": SCHEMA_VERSION, "scenario": s.name,
                      "seed": self.seed, "lockstep": self.lockstep, "autopilot": v.autopilot,
                      "sysid": v.sysid, "compid": v.compid, "physics_rate_hz": v.physics_rate_hz,
                      "attitude_rate_hz": s.telemetry.attitude_rate_hz,
                      "rate_time_constant_s": list(v.rate_time_constant_s),
                      "offboard_timeout_s": v.offboard_timeout_s,
                      "sensors": {"gyro_noise_rad_s": s.sensors.gyro_noise_rad_s,
                                  "attitude_noise_rad": s.sensors.attitude_noise_rad},
                      "faults": [_fault_params(i, f) for i, f in enumerate(s.faults)]})
        return self._tick_outputs()

    def step(self) -> list[m.Outbound]:
        """Advance one physics tick; return the messages due at the new tick."""
        t0 = self.t_s
        if self._vehicle_faults:
            self._apply_vehicle_faults()
        self.vehicle.step(self.dt_s, t0, self.pilot.sticks(t0))
        if self.vehicle.control != self._last_control:
            self._record({"kind": "control", "t_s": t0, "control": self.vehicle.control,
                          "previous": self._last_control})
            self._last_control = self.vehicle.control
        self.tick += 1
        return self._tick_outputs()

    def advance_to(self, tick: int) -> list[m.Outbound]:
        out: list[m.Outbound] = []
        while self.tick < tick:
            out.extend(self.step())
        return out

    def next_output_tick(self) -> int:
        """The next tick at which a message is due (the real-time server sleeps until then)."""
        ticks = [s.next_tick for s in self._streams.values() if s.next_tick is not None]
        for _, _, att, hb in self._spoofers:
            ticks += [t for t in (att.next_tick, hb.next_tick) if t is not None]
        return max(self.tick + 1, min(ticks))

    def finish(self, reason: str) -> None:
        """Record the end of the run."""
        self._record({"kind": "end", "t_s": self.t_s, "reason": reason, "counts": dict(self.counts)})

    # ---- inputs -------------------------------------------------------------------------

    def handle(self, msg: m.Inbound, source: str = "link") -> list[m.Outbound]:
        """Take one decoded message at the current tick; return the replies."""
        if source == "link":
            self.counts["received"] += 1
        for_us = getattr(msg, "target_system", 0) in (0, self.sysid)
        if isinstance(msg, m.SetpointIn):
            self._setpoint(msg, source)
        elif isinstance(msg, m.CommandIn):
            if for_us and msg.target_component in (0, self.compid):
                return self._count(self._command(msg, source))
        elif isinstance(msg, m.SetModeIn):
            if for_us:
                return self._count(self._set_mode(msg, source))
        elif isinstance(msg, m.HeartbeatIn):
            if (msg.sysid, msg.compid) not in self._peers:
                self._peers.add((msg.sysid, msg.compid))
                self._record({"kind": "peer", "t_s": self.t_s, "sysid": msg.sysid,
                              "compid": msg.compid, "mav_type": msg.mav_type,
                              "autopilot": msg.autopilot})
        elif isinstance(msg, (m.ParamRequestIn, m.ParamSetIn)):
            if for_us:
                return self._count(self._params(msg))
        elif isinstance(msg, m.MissionRequestIn):
            if for_us:
                return self._count([m.MissionCount(self.t_s, self.sysid, self.compid, msg.sysid,
                                                   msg.compid, msg.mission_type)])
        return []

    def _setpoint(self, sp: m.SetpointIn, source: str) -> None:
        if sp.target_system not in (0, self.sysid) or sp.target_component not in (0, self.compid):
            accepted, reason = False, f"addressed to {sp.target_system}/{sp.target_component}"
        else:
            accepted, reason = self.vehicle.apply_setpoint(sp, self.t_s)
        veh = self.vehicle
        in_control = accepted and veh.armed and behaviour(veh.config.autopilot, veh.mode) == "offboard"
        numbers = {"q": sp.q, "p_rad_s": sp.p_rad_s, "q_rad_s": sp.q_rad_s, "r_rad_s": sp.r_rad_s,
                   "thrust": sp.thrust, "thrust_body": sp.thrust_body}
        nonfinite = [k for k, v in numbers.items()
                     if not all(math.isfinite(x) for x in (v if isinstance(v, tuple) else (v,)))]
        self._record({"kind": "setpoint", "t_s": self.t_s, "source": source, "sysid": sp.sysid,
                      "compid": sp.compid, "target_system": sp.target_system,
                      "target_component": sp.target_component, "type_mask": sp.type_mask,
                      **numbers, "sender_time_s": sp.sender_time_s, "fields": sp.fields,
                      "nonfinite": nonfinite, "accepted": accepted, "reason": reason,
                      "in_control": in_control})

    def _command(self, cmd: m.CommandIn, source: str) -> list[m.Outbound]:
        veh, extra = self.vehicle, []
        if cmd.command == m.CMD_COMPONENT_ARM_DISARM:
            was = veh.armed
            result, reason = veh.arm(cmd.params[0] >= 0.5)
            if veh.armed != was:
                self._record({"kind": "armed", "t_s": self.t_s, "armed": veh.armed,
                              "source": source, "sysid": cmd.sysid, "compid": cmd.compid})
        elif cmd.command == m.CMD_DO_SET_MODE:
            mode = mode_from_command(veh.config.autopilot, *cmd.params[:3])
            result, reason = self._change_mode(mode, source, cmd.sysid, cmd.compid)
        elif cmd.command == m.CMD_REQUEST_AUTOPILOT_CAPABILITIES or (
                cmd.command == m.CMD_REQUEST_MESSAGE and int(cmd.params[0]) == m.MSG_ID_AUTOPILOT_VERSION):
            result, reason = m.RESULT_ACCEPTED, "autopilot version sent"
            extra = [m.AutopilotVersion(self.t_s, self.sysid, self.compid, veh.config.autopilot)]
        else:
            result, reason = m.RESULT_UNSUPPORTED, "not implemented by the mock"
        self._record_command(cmd.command, cmd.params, result, reason, source, cmd.sysid, cmd.compid)
        if source != "link":
            return []
        return [m.CommandAck(self.t_s, self.sysid, self.compid, cmd.command, result,
                             cmd.sysid, cmd.compid)] + extra

    def _set_mode(self, msg: m.SetModeIn, source: str) -> list[m.Outbound]:
        mode = mode_from_set_mode(self.vehicle.config.autopilot, msg.base_mode, msg.custom_mode)
        result, reason = self._change_mode(mode, source, msg.sysid, msg.compid)
        params = (float(msg.base_mode), float(msg.custom_mode), 0.0, 0.0, 0.0, 0.0, 0.0)
        self._record_command(11, params, result, reason, source, msg.sysid, msg.compid)
        return [m.CommandAck(self.t_s, self.sysid, self.compid, 11, result, msg.sysid, msg.compid)]

    def _change_mode(self, mode: str | None, source: str, sysid: int,
                     compid: int) -> tuple[int, str]:
        before = self.vehicle.mode
        result, reason = self.vehicle.set_mode(mode, self.t_s)
        if self.vehicle.mode != before:
            self._record({"kind": "mode", "t_s": self.t_s, "mode": self.vehicle.mode,
                          "previous": before, "source": source, "sysid": sysid, "compid": compid,
                          "custom_mode": custom_mode_number(self.vehicle.config.autopilot,
                                                            self.vehicle.mode)})
        return result, reason

    def _record_command(self, command: int, params: tuple[float, ...], result: int, reason: str,
                        source: str, sysid: int, compid: int) -> None:
        self._record({"kind": "command", "t_s": self.t_s, "source": source, "sysid": sysid,
                      "compid": compid, "command": command,
                      "name": _COMMAND_NAMES.get(command, f"MAV_CMD_{command}"),
                      "params": list(params), "result": result, "reason": reason})

    def parameters(self) -> list[tuple[str, float]]:
        """A few read-only parameters, named and scaled as the real autopilot's."""
        v, deg = self.vehicle.config, 180.0 / math.pi
        if v.autopilot == "px4":
            return [("MAV_SYS_ID", v.sysid), ("MAV_COMP_ID", v.compid),
                    ("COM_OF_LOSS_T", v.offboard_timeout_s),
                    ("MC_ACRO_R_MAX", v.acro_rate_rad_s[0] * deg),
                    ("MC_ACRO_P_MAX", v.acro_rate_rad_s[1] * deg),
                    ("MC_ACRO_Y_MAX", v.acro_rate_rad_s[2] * deg),
                    ("MPC_MAN_TILT_MAX", v.max_tilt_rad * deg)]
        return [("SYSID_THISMAV", v.sysid), ("GUID_TIMEOUT", v.offboard_timeout_s),
                ("ACRO_RP_RATE", v.acro_rate_rad_s[0] * deg),
                ("ACRO_Y_RATE", v.acro_rate_rad_s[2] * deg),
                ("ANGLE_MAX", v.max_tilt_rad * deg * 100.0)]

    def _params(self, msg: m.ParamRequestIn | m.ParamSetIn) -> list[m.Outbound]:
        table = self.parameters()
        names = [n for n, _ in table]
        if isinstance(msg, m.ParamRequestIn) and msg.name is None and msg.index < 0:
            wanted = range(len(table))
        elif msg.name in names:
            wanted = [names.index(msg.name)]
        elif isinstance(msg, m.ParamRequestIn) and 0 <= msg.index < len(table):
            wanted = [msg.index]
        else:
            wanted = []
        return [m.ParamValue(self.t_s, self.sysid, self.compid, table[i][0], float(table[i][1]),
                             i, len(table)) for i in wanted]

    # ---- outputs ------------------------------------------------------------------------

    def _count(self, out: list[m.Outbound]) -> list[m.Outbound]:
        self.counts["sent"] += len(out)
        return out

    def _tick_outputs(self) -> list[m.Outbound]:
        tick, t_s, veh = self.tick, self.t_s, self.vehicle
        for index, phase in self.schedule.transitions(tick):
            fault = self.scenario.faults[index]
            scheduled = fault.start_s if phase == "start" else fault.end_s
            self._record({"kind": "fault", "t_s": t_s, "phase": phase, "scheduled_s": scheduled,
                          **_fault_params(index, fault)})
        out: list[m.Outbound] = []
        ids = (t_s, self.sysid, self.compid)
        streams = self._streams
        if streams["heartbeat"].due(tick):
            out.append(m.Heartbeat(*ids, veh.config.autopilot, veh.mode, veh.armed))
        if streams["attitude"].due(tick):
            meas = self.sensors.sample(tick, veh.euler, veh.rates)
            self._record_state(meas)
            if meas is not None:
                out.append(m.Attitude(*ids, *meas.as_tuple()))
        if streams["attitude_target"].due(tick):
            q = veh.target_q if veh.target_q is not None else veh.q
            out.append(m.AttitudeTarget(*ids, q, *veh.cmd, veh.thrust, veh.target_q is not None))
        if streams["rc_channels"].due(tick):
            out.append(m.RcChannels(*ids, *self.pilot.sticks(t_s)))
        if streams["sys_status"].due(tick):
            out.append(m.SysStatus(*ids, veh.config.battery_v, 0.1))
        for index, fault, attitude, heartbeat in self._spoofers:
            active = self.schedule.active(index, tick)
            spoof_ids = (t_s, fault.sysid, fault.compid)
            if heartbeat.due(tick) and active:
                out.append(m.Heartbeat(*spoof_ids, veh.config.autopilot, veh.mode, veh.armed))
                self._record({"kind": "spoof", "t_s": t_s, "sysid": fault.sysid,
                              "compid": fault.compid, "message": "HEARTBEAT"})
            if attitude.due(tick) and active:
                out.append(m.Attitude(*spoof_ids, *fault.values))
                self._record({"kind": "spoof", "t_s": t_s, "sysid": fault.sysid,
                              "compid": fault.compid, "message": "ATTITUDE"})
        self._run_script(tick)
        return self._count(out)

    def _record_state(self, meas: Measurement | None) -> None:
        veh = self.vehicle
        roll, pitch, yaw = veh.euler
        try:
            euler_rates = dict(zip(("roll_rad_s", "pitch_rad_s", "yaw_rad_s"),
                                   body_to_euler_rates(roll, pitch, *veh.rates)))
        except ValueError:
            euler_rates = None
        sticks = self.pilot.sticks(self.t_s)
        self._record({"kind": "state", "t_s": self.t_s, "armed": veh.armed, "mode": veh.mode,
                      "control": veh.control, "true": _six((roll, pitch, yaw) + veh.rates),
                      "euler_rates": euler_rates,
                      "cmd": dict(zip(("p_rad_s", "q_rad_s", "r_rad_s"), veh.cmd)),
                      "thrust": veh.thrust,
                      "meas": None if meas is None else _six(meas.as_tuple()),
                      "sent": meas is not None,
                      "sticks": dict(zip(("roll", "pitch", "yaw", "throttle"), sticks))})

    # ---- the scripted offboard companion ----------------------------------------------

    def _run_script(self, tick: int) -> None:
        script = self.scenario.offboard
        if script is None:
            return
        ids = (script.sender_sysid, script.sender_compid, self.sysid, self.compid)
        rate = self.physics_rate_hz
        if self._script_stream is not None and self._script_stream.due(tick):
            segment = self._segment(self.t_s)
            if segment is not None:
                q = quat_from_euler(segment.roll_rad, segment.pitch_rad, segment.yaw_rad)
                fields = {"time_boot_ms": int(round(self.t_s * 1000)),
                          "target_system": self.sysid, "target_component": self.compid,
                          "type_mask": segment.type_mask, "q": list(q),
                          "body_roll_rate": segment.p_rad_s, "body_pitch_rate": segment.q_rad_s,
                          "body_yaw_rate": segment.r_rad_s, "thrust": segment.thrust}
                self._setpoint(m.SetpointIn(*ids, segment.type_mask, q, segment.p_rad_s,
                                            segment.q_rad_s, segment.r_rad_s, segment.thrust,
                                            (0.0, 0.0, -segment.thrust), self.t_s, fields),
                               "script")
        for when, command, params in (
                (script.arm_s, m.CMD_COMPONENT_ARM_DISARM, (1.0,)),
                (script.mode_s, m.CMD_DO_SET_MODE, self._mode_params(
                    script.mode or offboard_mode(self.vehicle.config.autopilot))),
                (script.disarm_s, m.CMD_COMPONENT_ARM_DISARM, (0.0,))):
            if when is not None and first_tick(when, rate) == tick:
                full = tuple(params) + (0.0,) * (7 - len(params))
                self._command(m.CommandIn(*ids, command, full), "script")  # type: ignore

    def _mode_params(self, mode: str) -> tuple[float, ...]:
        number = custom_mode_number(self.vehicle.config.autopilot, mode)
        if self.vehicle.config.autopilot == "px4":
            number >>= 16
        return (1.0, float(number), 0.0)

    def _segment(self, t_s: float) -> SetpointSegment | None:
        for segment in self.scenario.offboard.segments:  # type: ignore[union-attr]
            if segment.start_s <= t_s + 1e-9 < segment.end_s:
                return segment
        return None
