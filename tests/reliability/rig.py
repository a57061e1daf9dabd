"""An opened Daemon between a vehicle peer and an offboard peer on loopback UDP, served turn by turn
by the test (``pump``) on the real clock; and the checks every reliability test makes of it."""

from __future__ import annotations

import gc
import json
import math
import time
from dataclasses import replace

from daemon_peers import Peer, mavlink

from conftest import free_udp_port
from mavguard.config import DaemonConfig
from mavguard.daemon import Daemon
from mavguard.monitor import Monitor, MonitorSettings

PX4, QUAD, ARMED, OFFBOARD = 12, 2, 128 | 1, 6 << 16


def setpoint(codec, tag: int, rates, thrust: float = 0.5, mask: int = 128, q=(1.0, 0.0, 0.0, 0.0)):
    return codec.set_attitude_target_encode(tag, 1, 1, mask, list(q), *rates, thrust)


class Rig:
    """``vehicle`` (sysid 1, the flight controller) and ``client`` (255:190, the companion)."""

    def __init__(self, model, tmp_path, config: DaemonConfig | None = None, client_key=None, out_keys=None):
        config = config or DaemonConfig()
        if out_keys is not None:
            config = replace(config, links=replace(config.links, out_keys=out_keys))
        self.config, self.log_path = config, tmp_path / "log.jsonl"
        p_master, p_out = free_udp_port(), free_udp_port()
        self.vehicle = Peer(1, 1, bind_port=p_master)
        self.client = Peer(255, 190, ("127.0.0.1", p_out), key=client_key)
        self.monitor = Monitor(model, MonitorSettings.of(config))
        self.daemon = Daemon(self.monitor, config, f"udpout:127.0.0.1:{p_master}", [f"udpin:127.0.0.1:{p_out}"],
                             decision_log=self.log_path)
        try:
            self.daemon.open()
        except Exception:  # the peers' sockets would otherwise outlive the rig, and warn in the next test
            self.vehicle.close()
            self.client.close()
            raise
        self.open = True
        self.k = 0
        self.last_heartbeat_s = None
        """The clock just before the latest HEARTBEAT was sent (the daemon read it later)."""
        self.at_vehicle: list = []
        self.client.send(self.client.codec.heartbeat_encode(18, 8, 0, 0, 4))
        self.pump()
        self.telemetry()

    def close(self) -> None:
        if self.open:
            self.daemon.shutdown(timeout_s=0.0)
            self.open = False
        for p in (self.vehicle, self.client):
            p.close()
        gc.unfreeze()  # Daemon.open() froze what existed; give the test process its collector back

    def pump(self, turns: int = 3) -> None:
        """Serve a few turns; collect what reached the vehicle."""
        for _ in range(turns):
            self.daemon.step(0.0)
        if self.vehicle.sock.fileno() >= 0:  # a test may have closed it: the vehicle went away
            self.at_vehicle += [m for m in self.vehicle.poll(0.0) if m.get_type() != "BAD_DATA"]
        self.client.poll(0.0)

    def telemetry(self, roll: float = 0.0, pitch: float = 0.0, rates=(0.0, 0.0, 0.0), heartbeat: bool = True) -> None:
        """One HEARTBEAT (armed, OFFBOARD) and one ATTITUDE from the vehicle."""
        self.k += 1
        codec = self.vehicle.codec
        if heartbeat:
            self.last_heartbeat_s = time.monotonic()
            self.vehicle.send(codec.heartbeat_encode(QUAD, PX4, ARMED, OFFBOARD, 4))
        self.vehicle.send(codec.attitude_encode(10 * self.k, roll, pitch, 0.0, *rates))
        self.pump()

    def send(self, msg, peer=None) -> bytes:
        return (peer or self.client).send(msg)

    def raw(self, data: bytes, to_vehicle_side: bool = False) -> None:
        """Bytes as they are, from the client (or from the vehicle)."""
        if to_vehicle_side:
            self.vehicle.sock.sendto(data, self.vehicle.addr)
        else:
            self.client.sock.sendto(data, self.client.addr)

    def records(self) -> list[dict]:
        return [json.loads(line) for line in self.log_path.read_text().splitlines()]

    def decisions(self) -> list[dict]:
        return [r for r in self.records() if r["event"] == "decision"]

    def setpoints_at_vehicle(self) -> list:
        return [m for m in self.at_vehicle if m.get_type() == "SET_ATTITUDE_TARGET"]


def assert_only_checked_setpoints_reached_the_vehicle(rig: Rig) -> None:
    """Every SET_ATTITUDE_TARGET the vehicle got is one the filter let through: a forwarded
    request as it was, or a replacement or fallback the log shows as sent."""
    decisions = rig.decisions()
    sent = [tuple(round(v, 4) for v in (d["sent"]["body_roll_rate"], d["sent"]["body_pitch_rate"], d["sent"]["body_yaw_rate"]))
            for d in decisions if d["action"] in ("replace", "fallback")]
    forwarded = [tuple(round(v, 4) for v in d["request"]) for d in decisions if d["action"] == "forward" and d["request"]
                 and None not in d["request"]]
    allowed = set(sent) | set(forwarded)
    n_passed = sum(d["action"] in ("forward", "replace", "fallback") for d in decisions)
    got = rig.setpoints_at_vehicle()
    assert len(got) <= n_passed
    for m in got:
        rates = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
        assert all(math.isfinite(v) for v in rates)
        key = tuple(round(v, 4) for v in rates)
        assert key in allowed or (m.type_mask & 7) == 7, f"{key} reached the vehicle unchecked"


__all__ = ["Rig", "assert_only_checked_setpoints_reached_the_vehicle", "mavlink", "setpoint"]
