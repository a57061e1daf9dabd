"""Alarm gating: the policies' events become `Alarm` records, sent or held back.

A policy returns an `Event` (what happened, at which time, whether it matters while disarmed);
the `AlarmGate` decides whether it goes out: nothing alarms while the vehicle is disarmed except
``info``, ``link`` and forced events (a model mismatch), and every kind is rate-limited
(`mavguard.statustext.RateLimiter`, `AlarmConfig`'s intervals). A held-back alarm is still a
record (the decision log keeps it); the next one of its kind that goes out says how many were held.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .config import AlarmConfig
from .statustext import RateLimiter, severity_of

#: Kinds that are sent whether or not the vehicle is armed.
ALWAYS = ("info", "link")


class LogInfo(dict):
    """Record fields some of which are kept as computed and formatted (rounded) only when the
    record is made: a subclass's ``formats`` maps those keys to the function that formats a value
    (a class attribute, so that dict's own constructor builds one: a Python ``__init__`` doubled
    its cost). The setpoint filter's (`setpoint_filter.FilterLog`): its decision is sent before it
    is logged, and rounding a dozen numbers was a tenth of its work. A copy keeps the class;
    `record_fields` gives the fields as logged."""

    __slots__ = ()
    formats: dict = {}

    def copy(self) -> LogInfo:
        return type(self)(self)


def record_fields(info: dict) -> dict:
    """``info`` as a record holds it: a `LogInfo`'s values formatted, any other dict as it is."""
    if isinstance(info, LogInfo):
        formats = info.formats
        return {k: formats[k](v) if k in formats else v for k, v in info.items()}
    return info


@dataclass(slots=True)  # not frozen: a frozen __init__ costs ~1 us more, on the setpoint's path
class Event:
    """Something a policy wants the operator to know; ``force`` sends it while disarmed too."""

    kind: str
    text: str
    t_s: float
    info: dict = field(default_factory=dict)
    force: bool = False


@dataclass(slots=True)  # not frozen: a frozen __init__ costs ~1 us more, on the setpoint's path
class Alarm:
    """An event for the operator. ``send`` is False when disarmed or held back by the rate limit
    (it is still logged); ``held_back`` counts earlier alarms of this kind that were not sent."""

    kind: str
    severity: int
    text: str
    t_s: float
    send: bool
    held_back: int = 0
    info: dict = field(default_factory=dict)

    def record(self) -> dict:
        out = {"event": "alarm", "t_s": round(self.t_s, 6), "kind": self.kind, "severity": self.severity,
               "text": self.text, "sent": self.send}
        out.update(record_fields(self.info))
        return out


class AlarmGate:
    """``gate(event, armed)`` → `Alarm`; counts what it sends (``alarms``) and holds (``alarms_held``)
    into the ``counters`` it is given."""

    def __init__(self, settings: AlarmConfig, counters: dict):
        self.settings = settings
        self.counters = counters
        self._limiter = RateLimiter(settings.min_interval_s, settings.per_kind_interval_s)

    def gate(self, event: Event, armed: bool) -> Alarm:
        send, held = False, 0
        if armed or event.force or event.kind in ALWAYS:
            send, held = self._limiter.allow(event.kind, event.t_s)
        text = event.text
        if send:
            self.counters["alarms"] += 1
            if held:
                text = f"{text} (+{held})"
        else:
            self.counters["alarms_held"] += 1
        return Alarm(event.kind, severity_of(event.kind), text, event.t_s, send, held, event.info.copy())
