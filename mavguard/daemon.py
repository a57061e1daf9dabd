"""The in-line proxy: sockets and bytes around the Monitor.

One thread, one ``select`` loop. Bytes from each link are parsed with that link's pymavlink
codec (which also checks MAVLink 2 signatures where a key is configured). Everything is
forwarded unchanged -- the original bytes, re-signed only onto a signed link -- from the flight
controller to every ``--out`` and from each ``--out`` to the flight controller (and to the other
outs), except SET_ATTITUDE_TARGET from the offboard side, which the Monitor decides on: forward
the original, send its replacement or the fallback under the original target ids, or drop it.
mavguard's own HEARTBEAT and STATUSTEXT alarms go out under the vehicle's system id, component
191. Every decision and alarm is a JSON line in the decision log, with the counters.

The policy deciding on setpoints is a ``Monitor``, or ``PassThrough`` (the same interface,
deciding nothing) for a plain proxy: the latency baseline of ``mavguard bench``.

Life cycle: ``open()`` (a ``LinkError`` if a link cannot be opened), ``serve()`` (``run()`` with
SIGTERM and SIGINT asking it to stop, their previous handlers restored on return) or ``run()``
until ``request_stop()`` (signal-safe), then ``shutdown()`` drains in a fixed order within a
timeout on the daemon's clock. A link that fails while running is re-opened with backoff.
"""

from __future__ import annotations

import gc
import select
import signal
import socket
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .channel import Channel, channels, superseded
from .config import DaemonConfig
from .decision_log import DecisionLog
from .monitor import Alarm, Decision
from .passthrough import PassThrough
from .signing import refused_frame
from .statustext import INFO, TextIds, chunks

MAV_STATE_ACTIVE = 4
SETPOINT_ID = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_SETPOINT_FIELDS = tuple(mavlink.MAVLink_set_attitude_target_message.fieldnames)
LOGGED_COUNTERS = ("setpoints", "forwarded", "replaced", "fallback", "dropped", "alarms", "bad_packets")
MAX_BATCH = 4096
"""Most datagrams or stream chunks read from one offboard link in one turn (the flood bound)."""
SHUTDOWN_TIMEOUT_S = 0.5
"""How long ``shutdown()`` goes on reading what the links still hold before it closes them."""


class Daemon:
    """The proxy around ``policy`` (a ``Monitor``, or ``PassThrough``); ``clock`` gives seconds."""

    def __init__(self, policy, config: DaemonConfig, master: str, outs: list[str], decision_log=None,
                 clock=time.monotonic):
        if not outs:
            raise ValueError("at least one --out link is needed")
        self.policy = policy
        self.passthrough = isinstance(policy, PassThrough)  # sends no stop notice; logged at start
        policy.defer = True  # see step(): the rest of an ATTITUDE waits until nothing else does
        self.config = config
        self.clock = clock
        self.ids = [config.identity.system_id or 1, config.identity.component_id]
        self.links: list[Channel] = channels(config.links, master, outs, self.ids)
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
                        "passthrough": self.passthrough, "notes": list(self.policy.notes)})

    def request_stop(self) -> None:
        """Ask the loop to stop (safe from a signal handler)."""
        self._stop = True
        try:
            if self._wake_w is not None:
                self._wake_w.send(b"x")
        except OSError:
            pass

    def serve(self, signals=(signal.SIGTERM, signal.SIGINT)) -> None:
        """``run()`` with each of ``signals`` asking it to stop (main thread only); the handlers
        they had before are restored when it returns."""
        previous = {s: signal.getsignal(s) for s in signals}
        try:
            for s in signals:
                signal.signal(s, lambda *_: self.request_stop())
            self.run()
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)

    def run(self, until: float | None = None) -> None:
        """Serve until ``request_stop()`` (or the clock passes ``until``); then shut down."""
        try:
            while not self._stop and (until is None or self.clock() < until):
                self.step(0.05)
        finally:
            self.shutdown()

    def shutdown(self, timeout_s: float = SHUTDOWN_TIMEOUT_S) -> None:
        """Drain, in this order: what the links already hold is read and routed (each setpoint
        decided) until nothing waits or ``timeout_s`` has passed on the clock; the policy's
        deferred work; the stop notice (a STATUSTEXT, unless pass-through, while the vehicle link
        is open); the last counters record; the log; the links. Only the first step waits on
        traffic, so the rest always happens, whatever the links do."""
        deadline = self.clock() + timeout_s
        if self._wake_r is not None:  # open() completed
            while self.clock() < deadline:
                fds = self._link_fds(self.clock())
                ready = self._ready(list(fds))
                if not ready:
                    break
                self._read(fds, ready)
            self._alarms(self.policy.flush())
        now = self.clock()
        if not self.passthrough and self.master.link.is_open:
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
        """Timers (re-opens, HEARTBEAT, the policy's tick, counters), then whatever the links bring
        within ``timeout_s``, read and routed; then the policy's deferred work if nothing waits."""
        now = self.clock()
        self._timers(now)
        fds = {self._wake_r.fileno(): None, **self._link_fds(now)}
        wait = max(0.0, min(timeout_s, self._next_heartbeat - now))
        if now - self._last_rx < self.config.links.busy_poll_s:
            wait = 0.0  # links.busy_poll_s: spin rather than sleep for a while after a message
        try:
            ready, _, _ = select.select(list(fds), [], [], wait)
        except InterruptedError:
            return
        if not ready:
            return
        self._last_rx = self.clock()
        self._read(fds, ready)
        # the rest of the latest ATTITUDE (Kalman filter, detector) once nothing is waiting: a
        # setpoint that came with it is decided and sent first
        if not self._ready([fd for fd, st in fds.items() if st is not None and st.link.is_open]):
            self._alarms(self.policy.flush())

    def _link_fds(self, now: float) -> dict:
        """File descriptor -> link, for the open links (one whose descriptor is gone has failed)."""
        fds = {}
        for st in self.links:
            if st.link.is_open:
                try:
                    fds[st.link.fileno()] = st
                except OSError:
                    self._failed(st, now)
        return fds

    def _read(self, fds: dict, ready) -> None:
        """Read and route everything waiting on the ``ready`` descriptors (``None``: the wake-up)."""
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
                while st.role == "offboard" and len(chunks_in) < MAX_BATCH and len(chunks_in) % 256 == 0 and chunks_in:
                    more = st.link.read()  # all that waits: the newest setpoint of a flood is decided
                    if not more:
                        break
                    chunks_in += more
            except OSError:
                self._failed(st, self.clock())
                continue
            msgs = [m for data in chunks_in for m in self._parse(st, data)]
            if st.role == "offboard" and not self.passthrough:
                msgs = self._newest_setpoints(msgs)
            for msg in msgs:
                self._receive(st, msg)

    @staticmethod
    def _ready(fds) -> list:
        """Which of ``fds`` have bytes waiting now (a link that failed this turn is closed, and
        left out by the caller)."""
        if not fds:
            return []
        try:
            return select.select(fds, [], [], 0.0)[0]
        except (OSError, ValueError):  # InterruptedError included: decide again next turn
            return []

    def _timers(self, now: float) -> None:
        for st in self.links:
            if st.reopen(now, self.config.links.reopen_delay_s, self.config.links.reopen_max_s):
                self._alarms([self.policy.alarm("link", f"MG {st.name} link re-opened", now)])
        hz = self.config.identity.heartbeat_hz
        if hz > 0 and now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0 / hz
            self._learn_ids()
            for st in self.links:
                if st.link.is_open:
                    self._write(st, st.pack_own(st.codec.heartbeat_encode(self.config.identity.mav_type,
                                                                          mavlink.MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)))
        self._alarms(self.policy.tick(now))
        if now >= self._next_counters:
            self._next_counters = now + self.config.log.counters_interval_s
            self._write_counters(now, "periodic")

    def _failed(self, st: Channel, now: float) -> None:
        st.failed(now, self.config.links.reopen_delay_s)
        self._alarms([self.policy.alarm("link", f"MG {st.name} link dropped", now)])

    # ------------------------------------------------------------------ bytes in
    def _parse(self, st: Channel, data: bytes) -> list:
        """The messages in ``data`` (`Channel.parse`); what cannot be parsed is counted as bad packets."""
        msgs, bad = st.parse(data)
        if bad:
            self.policy.count("bad_packets", bad)
        self.packets += len(msgs)
        return msgs

    def _newest_setpoints(self, msgs: list) -> list:
        """A batch read at once from an offboard link less the setpoints `superseded` there (a drop
        decision each, counted), so a flood cannot queue up and what is decided is the latest."""
        old = superseded(msgs, self.config.links.setpoint_queue)
        if not old:
            return msgs
        now = self.clock()
        for i in sorted(old):
            msg = msgs[i]
            for item in self.policy.superseded(now, (msg.get_srcSystem(), msg.get_srcComponent())):
                self._act(item, None)
        return [msg for i, msg in enumerate(msgs) if i not in old]

    def _receive(self, st: Channel, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self._bad(st, msg)
            return
        if kind.startswith("UNKNOWN"):
            self.policy.count("unknown_ids")  # forwarded unchanged, as a router does; counted
        elif bytes(msg.get_msgbuf()[:1]) == b"\xfe":
            self.policy.count("mavlink1")  # parsed and routed as any other; counted
        try:
            self._route(st, msg, self.clock())
        except Exception as exc:  # noqa: BLE001 - one bad message must not stop the proxy
            self.policy.count("bad_packets")
            self.log.write({"event": "error", "t_s": round(self.clock(), 6), "link": st.name, "error": repr(exc)[:200]})

    def _bad(self, st: Channel, msg) -> None:
        data = bytes(msg.data)
        self.policy.count("bad_packets")
        refused = refused_frame(data, str(getattr(msg, "reason", "")))
        if refused is None:
            return
        msg_id, sender, unsigned = refused
        if msg_id == SETPOINT_ID and st.role == "offboard":
            for item in self.policy.rejected("unsigned" if unsigned else "bad signature", self.clock(), sender):
                self._act(item, None)
        else:
            self.policy.count("signing_rejected")

    def _route(self, st: Channel, msg, now: float) -> None:
        """Telemetry goes to every out; an offboard message the policy decides on (a setpoint the
        Monitor answers with a ``Decision``) goes as decided, any other to the vehicle (and the
        other outs)."""
        if st.role == "vehicle":
            items = self.policy.on_message(msg, now, "vehicle")
            for out in self.outs:
                self._forward(out, msg)
            self._alarms(items)
            return
        items = self.policy.on_message(msg, now, "offboard")
        if any(isinstance(item, Decision) for item in items):
            for item in items:
                self._act(item, msg)
            return
        self._alarms(items)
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
            rec["counters"] = {k: self.policy.counters.get(k, 0) for k in LOGGED_COUNTERS}
            self.log.write(rec)

    def _send_setpoint(self, fields: dict, request) -> None:
        st = self.master
        if not st.link.is_open:
            return
        msg = mavlink.MAVLink_set_attitude_target_message(**{k: fields[k] for k in _SETPOINT_FIELDS})
        if self.config.identity.setpoint_source == "sender" and request is not None:
            self._write(st, st.pack_as(msg, request))
        else:
            self._learn_ids()
            self._write(st, st.pack_own(msg))

    def _as_vehicle(self, st: Channel) -> bool:
        """Whether alarms go to this out link as the autopilot's own STATUSTEXT (README: alarms)."""
        return (self.config.alarms.source != "own" and st is not self.master and not self.passthrough
                and self.policy.vehicle is not None)

    def _forward(self, st: Channel, msg) -> None:
        if not st.link.is_open:
            return
        if self._as_vehicle(st) and (msg.get_srcSystem(), msg.get_srcComponent()) == self.policy.vehicle:
            try:
                self._write(st, st.pack_as_vehicle(msg, self.policy.vehicle))
                return
            except Exception:  # noqa: BLE001 - a message pymavlink cannot re-pack goes as it came
                pass
        elif self.config.alarms.source != "own" and st is not self.master:
            st.voice_from = msg.get_seq()  # before the vehicle is known, every message may be its
        self._write(st, st.forwarded(msg))

    def _write(self, st: Channel, buf: bytes) -> None:
        try:
            st.link.write(buf)
        except OSError:
            self._failed(st, self.clock())

    def _learn_ids(self) -> None:
        """mavguard's own messages take the vehicle's system id once it is known (unless configured)."""
        if self.config.identity.system_id is None and self.policy.vehicle is not None and self.policy.vehicle[0] != self.ids[0]:
            self.ids[0] = self.policy.vehicle[0]
            for st in self.links:
                st.codec.srcSystem = self.ids[0]

    def _alarms(self, items) -> None:
        for alarm in items:
            if isinstance(alarm, Alarm):
                self._emit(alarm)

    def _emit(self, alarm: Alarm) -> None:
        rec = alarm.record()
        rec["counters"] = {k: self.policy.counters.get(k, 0) for k in LOGGED_COUNTERS}
        self.log.write(rec)
        if not alarm.send:
            return
        self._learn_ids()
        targets = list(self.outs) + ([self.master] if self.config.alarms.to_vehicle else [])
        text_id = self.text_ids.next() if len(alarm.text.encode()) > 50 else 0
        for chunk in chunks(alarm.text, alarm.severity, text_id or 1):
            for st in targets:
                if st.link.is_open:
                    vehicle = self.policy.vehicle if self._as_vehicle(st) else None
                    for buf in st.statustext_frames(chunk, vehicle, vehicle_only=self.config.alarms.source == "autopilot"):
                        self._write(st, buf)

    def _write_counters(self, now: float, why: str) -> None:
        self.log.counters(now, why, dict(self.policy.counters, packets=self.packets), self.links)
