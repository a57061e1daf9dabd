"""The Monitor: decoded MAVLink messages and a timestamp in, decisions and alarms out.

Shared by ``mavguard run`` and ``mavguard replay``; pure (no sockets, no clock, no pymavlink).
The Monitor holds the vehicle's identity (sysid/compid, armed, mode, type, link liveness) and
dispatches each message to the policy it concerns, each in its own module with its own settings:

- `mavguard.decode`: every raw MAVLink unit and bit ends there (``time_boot_ms``, PWM µs,
  ``base_mode``, ``type_mask``); the policies see records with units in their names.
- ATTITUDE (the vehicle's) → `mavguard.health.Health` (`DetectorConfig`, `EstimatorConfig`):
  the Kalman filter, QoIs, margin, eq. 16–17, the sensor check, the outside-envelope warning.
- RC_CHANNELS → `mavguard.sticks.PilotSticks` (`RcConfig`): the pilot's demanded rates and the
  envelope warning in a rate mode.
- SET_ATTITUDE_TARGET from the offboard side → `mavguard.setpoint_filter.SetpointFilter`
  (`FilterConfig`): one `Decision`; a setpoint that cannot be checked is never forwarded.
- HEARTBEAT → the identity here (a vehicle type the model does not fit is a mismatch).
- Every policy returns `mavguard.alarms.Event`s; `mavguard.alarms.AlarmGate` (`AlarmConfig`)
  turns them into `Alarm`s: gated while disarmed and rate-limited.

How a new policy plugs in (replay, a new fault detector): give it a module, a settings dataclass
in `mavguard.config` (a YAML section, or fields of the section it belongs to) and a field of
`MonitorSettings`; build it in `Monitor.__init__` with what it reads (the model, its settings,
the selector) and call it from the dispatch of the message it concerns with the records it
needs (`decode`'s, the latest `VehicleState`, the identity as arguments). It returns its
decisions and `Event`s; `_emit` gates the events. A policy reads no sibling's state: what one
needs of another (the health checks need the filter's last `Command` and the pilot's rates)
the Monitor passes in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .alarms import Alarm, AlarmGate, Event
from .config import AlarmConfig, DaemonConfig, DetectorConfig, EstimatorConfig, FilterConfig, IdentityConfig, LinkConfig, RcConfig
from .decode import AttitudeDecoder, decode_heartbeat, decode_setpoint, decode_sticks, message_type, source
from .envelope import limits_of
from .health import Health, VehicleState
from .residual import QOI_NAMES
from .setpoint_filter import Decision, SetpointFilter
from .sticks import PilotSticks

__all__ = ["Alarm", "Decision", "Monitor", "MonitorSettings", "VehicleState"]

#: The input layout the daemon computes (its QoIs: `residual.QOI_NAMES`); a model of another cannot be used.
INPUTS = ("phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot")
COUNTERS = ("setpoints", "forwarded", "replaced", "fallback", "dropped", "unchecked", "attitude_setpoints",
            "alarms", "alarms_held", "telemetry", "foreign_attitude", "bad_attitude", "bad_packets",
            "signing_rejected", "superseded", "late_attitude")


@dataclass(frozen=True)
class MonitorSettings:
    """What the Monitor and its policies are set up with: their sections of the daemon's config."""

    filter: FilterConfig = field(default_factory=FilterConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    rc: RcConfig = field(default_factory=RcConfig)
    alarms: AlarmConfig = field(default_factory=AlarmConfig)
    vehicle_types: tuple[int, ...] = tuple(IdentityConfig().vehicle_types)
    """MAV_TYPEs the model fits (``identity.vehicle_types``)."""
    vehicle_timeout_s: float = LinkConfig().vehicle_timeout_s
    """No HEARTBEAT for this long: the vehicle link is lost (``links.vehicle_timeout_s``)."""

    @classmethod
    def of(cls, config: DaemonConfig) -> MonitorSettings:
        return cls(filter=config.filter, detector=config.detector, estimator=config.estimator, rc=config.rc,
                   alarms=config.alarms, vehicle_types=tuple(config.identity.vehicle_types),
                   vehicle_timeout_s=config.links.vehicle_timeout_s)


class Monitor:
    """``on_message(msg, t_s, origin)`` with ``origin`` ``"vehicle"`` or ``"offboard"``; ``tick(t_s)``."""

    def __init__(self, model, settings: MonitorSettings = MonitorSettings()):
        model.require(INPUTS, QOI_NAMES, limits_of(settings.filter.limits, "filter.limits"))
        self.model = model
        self.settings = settings
        self.defer = False
        """Leave an ATTITUDE sample's rest to `flush` (the daemon's choice; replay and tests flush at once)."""
        self.batch: list | None = None
        """Replay's: ``flush`` queues each sample here for `finish_batch` (None: each finished at its
        flush); other policies see the sample's first half meanwhile, as when the daemon defers."""
        self.counters = {k: 0 for k in COUNTERS}
        self.filter = SetpointFilter(model, settings.filter, self.counters)
        self.selector = self.filter.selector
        self.health = Health(model, settings.detector, settings.estimator)
        self.sticks = PilotSticks(settings.rc, settings.alarms.envelope_margin, self.selector)
        self.alarms = AlarmGate(settings.alarms, self.counters)
        self.notes: list[str] = self.filter.notes + self.health.notes
        self._attitude = AttitudeDecoder()
        self._pending = None
        self.vehicle: tuple[int, int] | None = None
        self.vehicle_type: int | None = None
        self.autopilot: int | None = None
        self.armed = False
        self.custom_mode: int | None = None
        self.mismatch: str | None = None
        self.state: VehicleState | None = None
        self._last_heartbeat_t_s: float | None = None
        self._link_lost = False
        self._stale = False
        self.prepare_selector = True
        """Compute the selector's state half with each ATTITUDE sample (`Selector.prepare`), ahead
        of the setpoints; replay turns it off for a log that cannot hold a setpoint."""
        self.stale_after_s: float | None = None
        """Age at which `tick` calls the attitude stale (``None``: ``filter.max_attitude_age_s``, as the
        daemon does); replay raises it for a log recorded slower than that. The filter's check is its own."""

    def on_message(self, msg, t_s: float, origin: str = "vehicle") -> list:
        kind = message_type(msg)
        if origin == "offboard":
            if kind == "SET_ATTITUDE_TARGET":
                return self._emit(self.filter.decide(decode_setpoint(msg, t_s), self.state, self.mismatch))
            return []
        self.counters["telemetry"] += 1
        if kind == "ATTITUDE":
            return self._on_attitude(msg, t_s)
        if kind == "HEARTBEAT":
            return self._on_heartbeat(msg, t_s)
        if kind == "RC_CHANNELS":
            return self._on_rc(msg, t_s)
        return []

    def tick(self, t_s: float) -> list:
        """Time-driven checks: vehicle link liveness and stale telemetry while armed."""
        events = []
        if self._last_heartbeat_t_s is not None and not self._link_lost:
            if t_s - self._last_heartbeat_t_s > self.settings.vehicle_timeout_s:
                self._link_lost = True
                events.append(Event("link", "MG vehicle link lost", t_s))
        max_age_s = self.stale_after_s or self.settings.filter.max_attitude_age_s
        if self.armed and self.state is not None and not self._stale and t_s - self.state.t_s > max_age_s:
            self._stale = True
            events.append(Event("stale", f"MG attitude stale >{max_age_s:g}s", t_s))
        return self._emit(events)

    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    def rejected(self, reason: str, t_s: float, sender=None) -> list:
        """A setpoint the link layer refused (bad signature): counted as dropped, one alarm."""
        self.counters["setpoints"] += 1
        self.counters["dropped"] += 1
        self.counters["signing_rejected"] += 1
        info = {"sender": None if sender is None else f"{sender[0]}:{sender[1]}"}
        return self._emit([Decision("drop", reason, t_s, None, info), Event("signing", f"MG {reason} setpoint refused", t_s, info)])

    def superseded(self, t_s: float, sender) -> list:
        """A setpoint a newer one from the same sender replaced before it was decided (a flood):
        counted as received and dropped, one drop decision, no alarm."""
        self.counters["setpoints"] += 1
        self.counters["dropped"] += 1
        self.counters["superseded"] += 1
        return [Decision("drop", "superseded", t_s, None, {"sender": f"{sender[0]}:{sender[1]}"})]

    def alarm(self, kind: str, text: str, t_s: float, info=None) -> Alarm:
        """An alarm raised outside the Monitor (a link dropped): same gating and rate limits."""
        return self.alarms.gate(Event(kind, text, t_s, dict(info or {})), self.armed)

    def fallback_setpoint(self, fields: dict, policy: str) -> dict:
        """The filter's fallback for a request's ``fields`` (`SetpointFilter.fallback_setpoint`)."""
        return self.filter.fallback_setpoint(fields, policy, self.state)

    def flush(self) -> list:
        """The deferred rest of the latest ATTITUDE sample, if any (`Health.finish`), and the
        selector's state half. The daemon calls it when no message is waiting, so a setpoint that
        arrives with the sample is decided first; its outcome is the same as without deferring."""
        if self._pending is None:
            return []
        pending, self._pending = self._pending, None
        if self.batch is not None:  # finished later, by finish_batch
            self.batch.append((pending, self.armed))
            done, events = pending.state, []
        else:
            done, events = self.health.finish(pending, self.armed)
        if self.state is pending.state:
            self.state = done
            if done.in_box and self.prepare_selector:
                self.selector.prepare(done.angles_rad)
        return self._emit(events)

    def finish_batch(self) -> list[tuple[VehicleState, list]]:
        """The samples ``flush`` queued, finished in one `Health.finish_batch`: per sample its state
        and its alarms, gated with the armed state at its flush (later than the messages between,
        the same alarms: the gate limits each kind on its own, and only Health raises these kinds)."""
        items, self.batch = self.batch, []
        out = []
        for (pending, armed), (done, events) in zip(items, self.health.finish_batch(items)):
            if self.state is pending.state:
                self.state = done
            out.append((done, [self.alarms.gate(e, armed) for e in events]))
        return out

    def _emit(self, items: list) -> list:
        """Decisions as they are, events through the alarm gate, in order."""
        return [self.alarms.gate(i, self.armed) if isinstance(i, Event) else i for i in items]

    def _on_heartbeat(self, msg, t_s):
        hb = decode_heartbeat(msg)
        if self.vehicle is None:
            if not hb.from_autopilot:
                return []
            self.vehicle = hb.sender
        if hb.sender != self.vehicle:
            return []
        events = []
        self._last_heartbeat_t_s = t_s
        if self._link_lost:
            self._link_lost = False
            events.append(Event("link", "MG vehicle link back", t_s))
        self.autopilot, self.vehicle_type, self.custom_mode = hb.autopilot, hb.mav_type, hb.custom_mode
        if hb.armed and not self.armed:
            self._stale = False
        self.armed = hb.armed
        if self.vehicle_type not in self.settings.vehicle_types and self.mismatch is None:
            self.mismatch = f"vehicle MAV_TYPE {self.vehicle_type} is not one the model fits"
            events.append(Event("mismatch", f"MG model mismatch: MAV_TYPE {self.vehicle_type}", t_s, force=True))
        return self._emit(events)

    def _on_attitude(self, msg, t_s):
        """What the setpoint filter needs of an ATTITUDE sample at once (`Health.sample`); the rest
        by `flush`, at once unless ``defer``."""
        src = source(msg)
        if self.vehicle is None or src != self.vehicle:
            self.counters["foreign_attitude"] += 1
            if self.vehicle is not None:
                return self._emit([Event("foreign", f"MG ATTITUDE from {src[0]}:{src[1]} ignored", t_s)])
            return []
        out = self.flush()  # the previous sample's rest first: the estimator sees every sample in order
        att = self._attitude.decode(msg, t_s)
        if att is None:
            self.counters["bad_attitude"] += 1
            self.state = None  # nothing can be checked against it
            return out
        self._stale = False
        self.state, self._pending = self.health.sample(att, self.armed, self.filter.command,
                                                       self.sticks.flown_rates_rad_s(self.custom_mode), self.custom_mode,
                                                       self.filter.recent_commands)
        self.counters["late_attitude"] = self.health.late_samples
        if not self.defer:
            out += self.flush()
        return out

    def _on_rc(self, msg, t_s):
        rc = self.settings.rc
        if not rc.enabled or (self.vehicle is not None and source(msg) != self.vehicle):
            return []
        return self._emit(self.sticks.update(decode_sticks(msg, rc), t_s, self.armed, self.custom_mode, self.state))
