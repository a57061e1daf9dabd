"""How the daemon stops: ``shutdown()`` called directly on a Daemon over loopback UDP with an injected
clock (no sleeps), pass-through routing, and one real SIGTERM to a real ``mavguard run``."""

from __future__ import annotations

import gc
import json
import math
import re

import pytest
from daemon_peers import Peer, start, stop, wait_for

from conftest import free_udp_port
from mavguard.config import DaemonConfig
from mavguard.daemon import Daemon
from mavguard.monitor import Monitor
from mavguard.passthrough import PassThrough

pytestmark = [pytest.mark.integration, pytest.mark.realtime]


class Clock:
    """Seconds that move only by ``step_s`` at each reading."""

    def __init__(self, t_s: float = 100.0, step_s: float = 0.0):
        self.t_s, self.step_s = t_s, step_s

    def __call__(self) -> float:
        t_s = self.t_s
        self.t_s += self.step_s
        return t_s


@pytest.fixture
def peers():
    """The test's peers (closed after it) and its daemons (shut down after it, if it did not)."""
    made = {"peers": [], "daemons": []}
    yield made
    for d in made["daemons"]:
        d.shutdown(timeout_s=0.0)
    for p in made["peers"]:
        p.close()
    gc.unfreeze()  # Daemon.open() froze what existed; give this test process its collector back


def _daemon(peers, policy, tmp_path, clock, outs: int = 1):
    """An opened Daemon between a vehicle peer and ``outs`` offboard peers, one turn served so that
    every link knows its peer; the peers' sockets are emptied."""
    p_master, ports = free_udp_port(), [free_udp_port() for _ in range(outs)]
    veh = Peer(1, 1, bind_port=p_master)
    clients = [Peer(255, 190 + i, ("127.0.0.1", p)) for i, p in enumerate(ports)]
    peers["peers"] += [veh, *clients]
    daemon = Daemon(policy, DaemonConfig(), f"udpout:127.0.0.1:{p_master}", [f"udpin:127.0.0.1:{p}" for p in ports],
                    decision_log=tmp_path / "log.jsonl", clock=clock)
    daemon.open()
    peers["daemons"].append(daemon)
    for c in clients:
        c.send(c.codec.heartbeat_encode(18, 8, 0, 0, 4))
    daemon.step(0.0)  # its HEARTBEAT to the vehicle; the clients' heartbeats read
    for p in (veh, *clients):
        p.poll(0.0)
    return daemon, veh, clients


def _records(tmp_path) -> list[dict]:
    return [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]


def _setpoint(peer, tag, rates):
    return peer.send(peer.codec.set_attitude_target_encode(tag, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], *rates, 0.5))


def test_shutdown_decides_what_the_links_hold_then_notice_counters_log_links(peers, quadrotor_model, tmp_path):
    daemon, veh, (client,) = _daemon(peers, Monitor(quadrotor_model), tmp_path, Clock())
    veh.send(veh.codec.heartbeat_encode(2, 12, 128, 6 << 16, 4))
    veh.send(veh.codec.attitude_encode(1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    _setpoint(client, 7, (0.1, 0.0, 0.0))
    daemon.shutdown()
    records = _records(tmp_path)
    events = [(r["event"], r.get("text")) for r in records]
    decision = events.index(("decision", None))
    notice = events.index(("alarm", "MG mavguard stopping"))
    assert decision < notice == len(records) - 2 and events[-1] == ("counters", None)
    assert records[decision]["request"] == [0.1, 0.0, 0.0]
    last = records[-1]
    assert last["why"] == "stop" and last["counters"]["setpoints"] == 1 and last["counters"]["packets"] == 4
    heard = [(m.get_type(), getattr(m, "text", "")) for m in client.poll(0.0)]
    assert heard.index(("ATTITUDE", "")) < heard.index(("STATUSTEXT", "MG mavguard stopping"))
    assert ("STATUSTEXT", "MG mavguard stopping") in [(m.get_type(), getattr(m, "text", "")) for m in veh.poll(0.0)]
    assert not any(st.link.is_open for st in daemon.links)
    daemon.log.write({"event": "late"})  # closed: nothing more reaches the file
    assert len(_records(tmp_path)) == len(records)


@pytest.mark.parametrize("step_s, drained", [(0.0, True), (1.0, False)], ids=["in time", "timed out"])
def test_shutdown_reads_what_waits_only_until_its_timeout_on_the_clock(peers, tmp_path, step_s, drained):
    clock = Clock()
    daemon, veh, (client,) = _daemon(peers, PassThrough(), tmp_path, clock)
    veh.send(veh.codec.attitude_encode(1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    clock.step_s = step_s  # 1 s a reading: past the 0.5 s timeout before the first read
    daemon.shutdown(timeout_s=0.5)
    assert ("ATTITUDE" in [m.get_type() for m in client.poll(0.0)]) == drained
    records = _records(tmp_path)
    assert records[-1]["event"] == "counters" and records[-1]["why"] == "stop"
    assert records[-1]["counters"] == {"packets": 2 if drained else 1}
    assert records[0]["passthrough"] is True and not [r for r in records if r["event"] == "alarm"]  # no stop notice
    assert not any(st.link.is_open for st in daemon.links)


def test_pass_through_forwards_a_setpoint_as_it_came_to_the_vehicle_and_the_other_out(peers, tmp_path):
    daemon, veh, (a, b) = _daemon(peers, PassThrough(), tmp_path, Clock(), outs=2)
    buf = _setpoint(a, 9, (math.nan, 0.0, 0.0))  # what the Monitor would never forward
    daemon.step(0.0)
    for peer in (veh, b):
        (got,) = [m for m in peer.poll(0.0) if m.get_type() == "SET_ATTITUDE_TARGET"]
        assert bytes(got.get_msgbuf()) == buf
    daemon.shutdown()
    assert not [r for r in _records(tmp_path) if r["event"] == "decision"]


@pytest.mark.timeout(180)
def test_one_sigterm_stops_mavguard_run_cleanly_with_the_counters_last(quadrotor_model_file, tmp_path):
    log = tmp_path / "decisions.jsonl"
    p_master, p_out = free_udp_port(), free_udp_port()
    veh = Peer(1, 1, bind_port=p_master)
    guard = start(["-m", "mavguard.cli", "run", "--master", f"udpout:127.0.0.1:{p_master}", "--out", f"udpin:127.0.0.1:{p_out}",
                   "--model", str(quadrotor_model_file), "--log", str(log)])
    client = Peer(255, 190, ("127.0.0.1", p_out))
    try:
        # serving (its HEARTBEAT goes out in the loop, after the handlers are in place), and the
        # offboard link knows the client (its HEARTBEAT is forwarded to the vehicle)
        wait_for(veh, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191, 60.0)
        wait_for(veh, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 255, 30.0,
                 keepalive=lambda: client.send(client.codec.heartbeat_encode(18, 8, 0, 0, 4)))
        _setpoint(client, 3, (0.1, 0.0, 0.0))  # in the daemon's socket now; decided before it stops
    finally:
        code, err = stop(guard)
        for p in (veh, client):
            p.close()
    assert code == 0, err
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert records[-2]["event"] == "alarm" and records[-2]["text"] == "MG mavguard stopping"
    assert records[-1]["event"] == "counters" and records[-1]["why"] == "stop"
    summary = re.search(r"stopped; setpoints (\d+): forwarded (\d+), replaced (\d+), fallback (\d+), dropped (\d+)", err)
    assert summary, err
    counters = records[-1]["counters"]
    assert [int(v) for v in summary.groups()] == [counters[k] for k in ("setpoints", "forwarded", "replaced", "fallback", "dropped")]
    assert counters["setpoints"] == 1
