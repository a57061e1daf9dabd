"""The pass-through policy: a plain proxy in the Monitor's place (``mavguard bench``'s baseline)."""

from __future__ import annotations

from .monitor import Alarm
from .statustext import INFO


class PassThrough:
    """The Monitor's interface, deciding nothing: every message, setpoints included, is forwarded
    as it came; it counts nothing, and its alarms (a link dropped) are logged but never sent."""

    notes = ()
    vehicle = None

    def __init__(self):
        self.defer = False
        self.counters: dict[str, int] = {}

    def on_message(self, msg, t_s: float, origin: str = "vehicle") -> list:
        return []

    def tick(self, t_s: float) -> list:
        return []

    def flush(self) -> list:
        return []

    def rejected(self, reason: str, t_s: float, sender=None) -> list:
        return []

    def count(self, name: str, n: int = 1) -> None:
        pass

    def alarm(self, kind: str, text: str, t_s: float, info=None) -> Alarm:
        return Alarm(kind, INFO, text, t_s, False, 0, dict(info or {}))
