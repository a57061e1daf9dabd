"""The in-line proxy: sockets and bytes around the Monitor.

One thread, one ``select`` loop. Bytes from each link are parsed with that link's pymavlink
codec (which also checks MAVLink 2 signatures where a key is configured). Everything is
forwarded unchanged -- the original bytes, re-signed only onto a signed link -- from the flight
controller to every ``--out`` and from each ``--out`` to the flight controller (and to the other
outs), except SET_ATTITUDE_TARGET from the offboard side, which the Monitor decides on: forward
the original, send its replacement or the fallback under the original target ids, or drop it.
mavguard's own HEARTBEAT and STATUSTEXT alarms go out under the vehicle's system id, component
191. Every decision and alarm is a JSON line in the decision log, with the counters.

Life cycle: ``open()`` (a ``LinkError`` if a link cannot be opened), ``run()`` until
``request_stop()`` (signal-safe), then ``shutdown()`` drains in a fixed order: a last STATUSTEXT,
the counters, the log, the links. A link that fails while running is re-opened with backoff.
"""

from __future__ import annotations

import gc
import json
import select
import socket
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .config import DaemonConfig
from .errors import ConfigError
from .link import Link, parse_connection
from .monitor import Alarm, Decision
from .signing import message_ids, parse_key, setup
from .statustext import INFO, TextIds, chunks

MAV_STATE_ACTIVE = 4
SETPOINT_ID = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_SETPOINT_FIELDS = tuple(mavlink.MAVLink_set_attitude_target_message.fieldnames)
LOGGED_COUNTERS = ("setpoints", "forwarded", "replaced", "fallback", "dropped", "alarms", "bad_packets")


def _codec(system: int, component: int):
    codec = mavlink.MAVLink(None, system, component)
    codec.robust_parsing = True
    return codec


class DecisionLog:
    """JSON lines, one flush per line (a crash loses nothing that was decided)."""

    def __init__(self, path):
        self.path = None if path is None else Path(path)
        self._fh = None
        if self.path is not None:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._fh = self.path.open("a", buffering=1)
            except OSError as exc:
                raise ConfigError("log.decision_log", f"cannot open {self.path}: {exc.strerror}", "a writable file") from None

    def write(self, record: dict) -> None:
        if self._fh is not None:
            self._fh.write(json.dumps(record, allow_nan=False, default=_jsonable) + "\n")

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def _jsonable(value):
    try:
        return float(value)
    except (TypeError, ValueError):
        return str(value)


class _LinkState:
    """A link with its codecs: ``codec`` parses and packs mavguard's own messages; ``resign``
    (sharing the signing state) re-packs forwarded messages under their original header."""

    def __init__(self, name: str, link: Link, role: str, key: bytes | None, link_id: int, allow_unsigned: set[int], ids):
        self.name, self.link, self.role, self.key = name, link, role, key
        self.codec = _codec(*ids)
        self.resign = _codec(*ids)
        if key is not None:
            setup(self.codec, key, link_id, allow_unsigned)
            self.resign.signing = self.codec.signing
        self.retry_at = 0.0
        self.delay = 0.0
        self.voice = _codec(*ids)
        """Packs the vehicle's messages under its own ids with this link's sequence (``alarms.source: autopilot``)."""
        self.voice_from: int | None = None
        """The vehicle's last sequence number forwarded as it came: the renumbered sequence carries on from it."""
        if key is not None:
            self.voice.signing = self.codec.signing


class Daemon:
    """``monitor=None`` makes a pass-through proxy (the latency baseline of ``mavguard bench``)."""

    def __init__(self, monitor, config: DaemonConfig, master: str, outs: list[str], decision_log=None,
                 clock=time.monotonic):
        if not outs:
            raise ValueError("at least one --out link is needed")
        self.monitor = monitor
        if monitor is not None:
            monitor.defer = True  # see step(): the rest of an ATTITUDE waits until nothing else does
        self.config = config
        self.clock = clock
        lc = config.links
        allow = message_ids(lc.allow_unsigned, mavlink)
        keys = [lc.master_key] + [lc.out_keys[i] if i < len(lc.out_keys) else None for i in range(len(outs))]
        names = ["master"] + [f"out{i + 1}" for i in range(len(outs))]
        self.ids = [config.identity.system_id or 1, config.identity.component_id]
        self.links: list[_LinkState] = []
        for i, (name, conn, key) in enumerate(zip(names, [master] + list(outs), keys)):
            secret = None if key is None else parse_key(key, "links.master_key" if i == 0 else f"links.out_keys[{i - 1}]")
            self.links.append(_LinkState(name, Link(name, parse_connection(conn, lc.baud)), "vehicle" if i == 0 else "offboard",
                                         secret, i + 1, allow, self.ids))
        self.master = self.links[0]
        self.outs = self.links[1:]
        self._log_path = decision_log if decision_log is not None else config.log.decision_log
        self.log = DecisionLog(None)
        self.text_ids = TextIds()
        self._stop = False
        self._wake_r = self._wake_w = None
        self._next_heartbeat = 0.0
        self._next_counters = 0.0
        self._last_rx = -float("inf")
        self.packets = 0

    # ------------------------------------------------------------------ life cycle
    def open(self) -> None:
        """Open the log and every link (``LinkError`` / ``ConfigError`` if one cannot be opened)."""
        self.log = DecisionLog(self._log_path)
        try:
            for st in self.links:
                st.link.open()
        except Exception:
            for st in self.links:
                st.link.close()
            self.log.close()
            raise
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        # everything loaded so far (pymavlink's dialect, the model) lives as long as the daemon: move
        # it out of the collector's reach, or a full collection stalls a setpoint by tens of ms
        gc.collect()
        gc.freeze()
        now = self.clock()
        self._next_heartbeat = now
        self._next_counters = now + self.config.log.counters_interval_s
        self.log.write({"event": "start", "t_s": round(now, 6), "links": {s.name: s.link.endpoint.text for s in self.links},
                        "passthrough": self.monitor is None,
                        "notes": [] if self.monitor is None else list(self.monitor.notes)})

    def request_stop(self) -> None:
        """Ask the loop to stop (safe from a signal handler)."""
        self._stop = True
        try:
            if self._wake_w is not None:
                self._wake_w.send(b"x")
        except OSError:
            pass

    def run(self, until: float | None = None) -> None:
        """Serve until ``request_stop()`` (or the clock passes ``until``); then shut down."""
        try:
            while not self._stop and (until is None or self.clock() < until):
                self.step(0.05)
        finally:
            self.shutdown()

    def shutdown(self) -> None:
        now = self.clock()
        if self.monitor is not None and self.master.link.is_open:
            self._emit(Alarm("info", INFO, "MG mavguard stopping", now, True))
        self._write_counters(now, "stop")
        self.log.close()
        for st in self.links:
            st.link.close()
        for s in (self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        self._wake_r = self._wake_w = None

    # ------------------------------------------------------------------ one turn of the loop
    def step(self, timeout_s: float) -> None:
        now = self.clock()
        self._timers(now)
        fds = {self._wake_r.fileno(): None}
        for st in self.links:
            if st.link.is_open:
                try:
                    fds[st.link.fileno()] = st
                except OSError:
                    self._failed(st, now)
        wait = max(0.0, min(timeout_s, self._next_heartbeat - now))
        if now - self._last_rx < self.config.links.busy_poll_s:
            wait = 0.0  # links.busy_poll_s: spin rather than sleep for a while after a message
        try:
            ready, _, _ = select.select(list(fds), [], [], wait)
        except InterruptedError:
            return
        if ready:
            self._last_rx = self.clock()
        for fd in ready:
            st = fds[fd]
            if st is None:
                try:
                    self._wake_r.recv(64)
                except OSError:
                    pass
                continue
            try:
                chunks_in = st.link.read()
            except OSError:
                self._failed(st, self.clock())
                continue
            for data in chunks_in:
                self._receive(st, data)
        if self.monitor is not None and ready:
            # the rest of the latest ATTITUDE (Kalman filter, detector) once nothing is waiting: a
            # setpoint that came with it is decided and sent first
            if not self._waiting([fd for fd, st in fds.items() if st is not None and st.link.is_open]):
                self._alarms(self.monitor.flush())

    @staticmethod
    def _waiting(fds) -> bool:
        """Whether any of the links' ``fds`` has bytes waiting now (a link that failed this turn is
        closed, and left out by the caller)."""
        try:
            return bool(select.select(fds, [], [], 0.0)[0])
        except (OSError, ValueError):  # InterruptedError included: decide again next turn
            return False

    def _timers(self, now: float) -> None:
        for st in self.links:
            if not st.link.is_open and now >= st.retry_at:
                try:
                    st.link.open()
                    st.delay = 0.0
                    self._alarms([self._make_alarm("link", f"MG {st.name} link re-opened", now)])
                except Exception:
                    st.delay = min(max(st.delay * 2, self.config.links.reopen_delay_s), self.config.links.reopen_max_s)
                    st.retry_at = now + st.delay
        hz = self.config.identity.heartbeat_hz
        if hz > 0 and now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0 / hz
            self._learn_ids()
            for st in self.links:
                if st.link.is_open:
                    self._send_own(st, st.codec.heartbeat_encode(self.config.identity.mav_type, mavlink.MAV_AUTOPILOT_INVALID,
                                                                 0, 0, MAV_STATE_ACTIVE))
        if self.monitor is not None:
            self._alarms(self.monitor.tick(now))
        if now >= self._next_counters:
            self._next_counters = now + self.config.log.counters_interval_s
            self._write_counters(now, "periodic")

    def _failed(self, st: _LinkState, now: float) -> None:
        st.link.fail()
        st.delay = self.config.links.reopen_delay_s
        st.retry_at = now + st.delay
        self._alarms([self._make_alarm("link", f"MG {st.name} link dropped", now)])

    # ------------------------------------------------------------------ bytes in
    def _receive(self, st: _LinkState, data: bytes) -> None:
        try:
            msgs = st.codec.parse_buffer(data) or []
        except Exception:  # a bad packet is counted, never fatal
            self._count("bad_packets")
            return
        for msg in msgs:
            self.packets += 1
            if msg.get_type() == "BAD_DATA":
                self._bad(st, msg)
                continue
            try:
                self._route(st, msg, self.clock())
            except Exception as exc:  # noqa: BLE001 - one bad message must not stop the proxy
                self._count("bad_packets")
                self.log.write({"event": "error", "t_s": round(self.clock(), 6), "link": st.name, "error": repr(exc)[:200]})

    def _bad(self, st: _LinkState, msg) -> None:
        data = bytes(msg.data)
        self._count("bad_packets")
        if "signature" in str(getattr(msg, "reason", "")).lower() and len(data) >= 10 and data[0] == 0xFD:
            msg_id = data[7] | data[8] << 8 | data[9] << 16
            if msg_id == SETPOINT_ID and self.monitor is not None and st.role == "offboard":
                now = self.clock()
                unsigned = not (data[2] & mavlink.MAVLINK_IFLAG_SIGNED)
                for item in self.monitor.rejected("unsigned" if unsigned else "bad signature", now, (data[5], data[6])):
                    self._act(item, None)
            elif self.monitor is not None:
                self.monitor.count("signing_rejected")

    def _route(self, st: _LinkState, msg, now: float) -> None:
        if st.role == "vehicle":
            items = [] if self.monitor is None else self.monitor.on_message(msg, now, "vehicle")
            for out in self.outs:
                self._forward(out, msg)
            self._alarms(items)
            return
        if msg.get_type() == "SET_ATTITUDE_TARGET" and self.monitor is not None:
            items = self.monitor.on_message(msg, now, "offboard")
            for item in items:
                self._act(item, msg)
            return
        if self.monitor is not None:
            self._alarms(self.monitor.on_message(msg, now, "offboard"))
        self._forward(self.master, msg)
        if self.config.links.route_between_outs:
            for out in self.outs:
                if out is not st:
                    self._forward(out, msg)

    # ------------------------------------------------------------------ bytes out
    def _act(self, item, msg) -> None:
        if isinstance(item, Alarm):
            self._alarms([item])
            return
        if isinstance(item, Decision):
            if item.action == "forward" and msg is not None:
                self._forward(self.master, msg)
            elif item.action in ("replace", "fallback") and item.setpoint is not None:
                self._send_setpoint(item.setpoint, msg)
            rec = item.record()
            rec["counters"] = {k: self.monitor.counters.get(k, 0) for k in LOGGED_COUNTERS}
            self.log.write(rec)

    def _send_setpoint(self, fields: dict, request) -> None:
        st = self.master
        if not st.link.is_open:
            return
        values = {k: fields[k] for k in _SETPOINT_FIELDS}
        if self.config.identity.setpoint_source == "sender" and request is not None:
            codec = st.resign
            codec.srcSystem, codec.srcComponent = request.get_srcSystem(), request.get_srcComponent()
            codec.seq = (request.get_seq() + 1) % 256
            buf = mavlink.MAVLink_set_attitude_target_message(**values).pack(codec)
        else:
            self._learn_ids()
            buf = self._pack_own(st, mavlink.MAVLink_set_attitude_target_message(**values))
        self._write(st, buf)

    def _as_vehicle(self, st: _LinkState) -> bool:
        """Whether alarms go to this out link as the autopilot's own STATUSTEXT (README: alarms)."""
        return (self.config.alarms.source != "own" and st is not self.master and self.monitor is not None
                and self.monitor.vehicle is not None)

    def _pack_as_vehicle(self, st: _LinkState, msg) -> bytes:
        """``msg`` under the vehicle's (sysid, compid), numbered in this link's own sequence of the
        vehicle's messages, so an alarm slipped in leaves no gap or repeat a ground station counts as loss."""
        codec = st.voice
        if st.voice_from is not None:
            codec.seq, st.voice_from = (st.voice_from + 1) % 256, None
        codec.srcSystem, codec.srcComponent = self.monitor.vehicle
        buf = msg.pack(codec)
        codec.seq = (codec.seq + 1) % 256
        return bytes(buf)

    def _forward(self, st: _LinkState, msg) -> None:
        if not st.link.is_open:
            return
        if self._as_vehicle(st) and (msg.get_srcSystem(), msg.get_srcComponent()) == self.monitor.vehicle:
            try:
                self._write(st, self._pack_as_vehicle(st, msg))
                return
            except Exception:  # noqa: BLE001 - a message pymavlink cannot re-pack goes as it came
                pass
        elif self.config.alarms.source != "own" and st is not self.master and self.monitor is not None:
            st.voice_from = msg.get_seq()  # before the vehicle is known, every message may be its
        buf = msg.get_msgbuf()
        if st.key is not None and msg.get_type() != "UNKNOWN" and bytes(buf[:1]) == b"\xfd":
            codec = st.resign
            codec.srcSystem, codec.srcComponent, codec.seq = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()
            try:
                buf = msg.pack(codec)  # the same message under its own header, signed for this link
            except Exception:  # noqa: BLE001 - a message pymavlink cannot re-pack goes as it came
                pass
        self._write(st, bytes(buf))

    def _write(self, st: _LinkState, buf: bytes) -> None:
        try:
            st.link.write(buf)
        except OSError:
            self._failed(st, self.clock())

    def _pack_own(self, st: _LinkState, msg) -> bytes:
        buf = msg.pack(st.codec)
        st.codec.seq = (st.codec.seq + 1) % 256
        return buf

    def _send_own(self, st: _LinkState, msg) -> None:
        self._write(st, self._pack_own(st, msg))

    def _learn_ids(self) -> None:
        if self.config.identity.system_id is None and self.monitor is not None and self.monitor.vehicle is not None:
            system = self.monitor.vehicle[0]
            if system != self.ids[0]:
                self.ids[0] = system
                for st in self.links:
                    st.codec.srcSystem = system

    def _make_alarm(self, kind: str, text: str, now: float) -> Alarm:
        if self.monitor is not None:
            return self.monitor.alarm(kind, text, now)
        return Alarm(kind, INFO, text, now, False)

    def _alarms(self, items) -> None:
        for alarm in items:
            if isinstance(alarm, Alarm):
                self._emit(alarm)

    def _emit(self, alarm: Alarm) -> None:
        rec = alarm.record()
        if self.monitor is not None:
            rec["counters"] = {k: self.monitor.counters.get(k, 0) for k in LOGGED_COUNTERS}
        self.log.write(rec)
        if not alarm.send:
            return
        self._learn_ids()
        targets = list(self.outs) + ([self.master] if self.config.alarms.to_vehicle else [])
        text_id = self.text_ids.next() if len(alarm.text.encode()) > 50 else 0
        for chunk in chunks(alarm.text, alarm.severity, text_id or 1):
            for st in targets:
                if not st.link.is_open:
                    continue
                message = st.codec.statustext_encode(chunk.severity, chunk.text, chunk.id, chunk.chunk_seq)
                if self._as_vehicle(st):
                    self._write(st, self._pack_as_vehicle(st, message))
                    if self.config.alarms.source == "autopilot":
                        continue
                self._send_own(st, message)

    def _count(self, name: str) -> None:
        if self.monitor is not None:
            self.monitor.count(name)

    def _write_counters(self, now: float, why: str) -> None:
        counters = dict(self.monitor.counters) if self.monitor is not None else {}
        counters["packets"] = self.packets
        self.log.write({"event": "counters", "t_s": round(now, 6), "why": why, "counters": counters,
                        "links": {s.name: {"open": s.link.is_open, "opens": s.link.opens, "failures": s.link.failures}
                                  for s in self.links}})

