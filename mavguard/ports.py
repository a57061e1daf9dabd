"""Loopback ports for the commands that start their own peers (`mavguard bench`, `mavguard stress`,
``make demo``) and for the tests.

Choosing a port by binding port 0 and closing the socket leaves a window: until the daemon binds
that port, the kernel may hand it to any other socket bound to 0 (a daemon's ``udpout`` link, a
peer's sender), and the daemon then fails with "Address already in use" (the test suite's CI did,
once). A `PortPicker` hands out ports below the kernel's ephemeral range instead, where no bind(0)
lands, each checked by binding it; only where that range cannot be read does it fall back to
bind(0).
"""

from __future__ import annotations

import os
import socket
from collections.abc import Sequence
from pathlib import Path

LOWEST = 10_000
"""The lowest port handed out: above the registered services most machines run."""


def ephemeral_low() -> int | None:
    """The lowest port the kernel hands a socket bound to 0 (Linux), or None where it cannot be read."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def below_ephemeral(part: int = 0, parts: int = 1) -> range | None:
    """Part ``part`` of ``parts`` equal slices of the ports from `LOWEST` up to the ephemeral
    range (one per process that hands out ports at the same time, so two never hand out the same
    one), or None where fewer than 2,000 such ports exist."""
    lo, hi = LOWEST, ephemeral_low() or 0
    if hi - lo < 2_000:
        return None
    width = (hi - lo) // max(parts, 1)
    return range(lo + part * width, lo + (part + 1) * width)


class PortPicker:
    """Hands out loopback ports from ``ports``, each once per pass over it, starting at ``start``
    (an index into ``ports``); a port something is bound to is skipped. With ``ports`` None (or
    every one taken), a port from bind(0)."""

    def __init__(self, ports: Sequence[int] | None, start: int = 0):
        self.ports, self._next = ports, start

    def free(self, kind: int = socket.SOCK_DGRAM) -> int:
        """A port of socket type ``kind`` on 127.0.0.1 that nothing is bound to right now."""
        for _ in range(len(self.ports) if self.ports else 0):
            port = self.ports[self._next % len(self.ports)]
            self._next += 1
            with socket.socket(socket.AF_INET, kind) as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    continue
            return port
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]


# Commands run in processes of their own, and two may run at once: each starts at a place its
# process id picks (not random: nothing about a port affects a result).
_PICKER = PortPicker(below_ephemeral(), start=os.getpid() * 7_919)


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port of socket type ``kind`` on 127.0.0.1 that nothing is bound to right now, below the
    ephemeral range (`PortPicker`)."""
    return _PICKER.free(kind)
