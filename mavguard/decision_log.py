"""The daemon's decision log: JSON lines, one per decision, alarm and counters record."""

from __future__ import annotations

import json
from pathlib import Path

from .errors import ConfigError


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

    def counters(self, now: float, why: str, counters: dict, channels) -> None:
        """The counters record: the policy's counters and each channel's link state."""
        self.write({"event": "counters", "t_s": round(now, 6), "why": why, "counters": counters,
                    "links": {s.name: {"open": s.link.is_open, "opens": s.link.opens, "failures": s.link.failures,
                                       "kernel_drops": s.link.kernel_drops()} for s in channels}})

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def _jsonable(value):
    try:
        return float(value)
    except (TypeError, ValueError):
        return str(value)
