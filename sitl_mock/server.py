"""The loops that drive a ``Simulation``: in real time over a link, or in lockstep.

- ``RealtimeServer`` keeps the simulation's tick clock on the wall clock: it sleeps in
  ``select`` until the next message is due or bytes arrive, steps the simulation up to now,
  and hands each received message to it at the tick it arrived in.
- ``LockstepRunner`` steps the virtual clock as fast as it can to the end of the run, sending
  what is due (if there is a link) and polling the link between output ticks. With no input,
  or the scenario's scripted offboard companion only, equal seeds give equal bytes.

Both stop on ``shutdown()`` (the seam tests call) or, inside ``handle_signals()``, on SIGINT or
SIGTERM; they then record the end in the ground truth, flush and close, in that order.
"""

from __future__ import annotations

import contextlib
import math
import select
import signal
import threading
import time
from typing import Iterator

from sitl_mock.codec import Codec
from sitl_mock.messages import Outbound
from sitl_mock.simulation import Simulation
from sitl_mock.tlog import TlogWriter
from sitl_mock.transport import Link

_MAX_WAIT_S = 0.05  # longest sleep, so that shutdown() is seen promptly


class _Runner:
    def __init__(self, simulation: Simulation, link: Link | None = None,
                 tlog: TlogWriter | None = None, duration_s: float | None = None) -> None:
        self.simulation = simulation
        self.link = link
        self.tlog = tlog
        self.duration_s = duration_s
        self.codec = Codec()
        self._stop = threading.Event()
        self._stop_reason = "shutdown"

    def shutdown(self, reason: str = "shutdown") -> None:
        """Ask the loop to stop after the current tick (safe from any thread)."""
        self._stop_reason = reason
        self._stop.set()

    @contextlib.contextmanager
    def handle_signals(self) -> Iterator[None]:
        """Within this block SIGINT and SIGTERM call ``shutdown("signal")``; the previous
        handlers are restored after. A no-op outside the main thread."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
        for sig in previous:
            signal.signal(sig, lambda _n, _f: self.shutdown("signal"))
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _t_us(self, out: Outbound) -> int:
        raise NotImplementedError

    def _send(self, outs: list[Outbound]) -> None:
        for out in outs:
            packet = self.codec.encode(out)
            # the record holds what was sent: on a link, what reached a peer (an udpin link
            # sends nothing until a peer has spoken); without a link, everything
            sent = self.link.send(packet) if self.link is not None else True
            if self.tlog is not None and sent:
                self.tlog.write(self._t_us(out), packet)

    def _receive(self) -> None:
        if self.link is None:
            return
        for peer, data in self.link.recv():
            for msg in self.codec.decode(data, peer):
                self._send(self.simulation.handle(msg))

    def _finish(self, reason: str) -> str:
        sim = self.simulation
        sim.counts["bad_packets"] = self.codec.bad_packets
        if self.link is not None:
            sim.counts["send_errors"] = self.link.send_errors
        sim.finish(reason)
        if self.tlog is not None:
            self.tlog.flush()
        return reason


class RealtimeServer(_Runner):
    """Runs the simulation against the wall clock until ``duration_s`` or ``shutdown()``."""

    def _t_us(self, out: Outbound) -> int:
        return int(time.time() * 1e6)

    def run(self) -> str:
        """Run; returns why it stopped (``duration``, ``signal`` or ``shutdown``)."""
        sim = self.simulation
        rate = sim.physics_rate_hz
        origin = time.monotonic()
        end_tick = None if self.duration_s is None else round(self.duration_s * rate)
        self._send(sim.start())
        while True:
            if self._stop.is_set():
                return self._finish(self._stop_reason)
            now_tick = math.floor((time.monotonic() - origin) * rate)
            if end_tick is not None and now_tick >= end_tick:
                self._send(sim.advance_to(end_tick))
                return self._finish("duration")
            self._send(sim.advance_to(now_tick))
            self._receive()
            if self.tlog is not None:
                self.tlog.flush()  # readable while the run goes on
            due_s = sim.next_output_tick() / rate
            wait_s = min(_MAX_WAIT_S, max(0.0, due_s - (time.monotonic() - origin)))
            socks = self.link.sockets() if self.link is not None else []
            if socks:
                select.select(socks, [], [], wait_s)
            else:
                time.sleep(wait_s)


class LockstepRunner(_Runner):
    """Runs the simulation on its virtual clock, as fast as it goes, for ``duration_s``."""

    def _t_us(self, out: Outbound) -> int:
        return int(round(out.t_s * 1e6))

    def run(self) -> str:
        if self.duration_s is None:
            raise ValueError("a lockstep run needs a duration")
        sim = self.simulation
        end_tick = round(self.duration_s * sim.physics_rate_hz)
        self._send(sim.start())
        while sim.tick < end_tick:
            if self._stop.is_set():
                return self._finish(self._stop_reason)
            outs = sim.step()
            if outs:
                self._send(outs)
                self._receive()
        return self._finish("duration")
