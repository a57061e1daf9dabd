"""The daemon's links over real loopback sockets with plain pymavlink peers: MAVLink 2 signing,
and a flight-controller link that drops and is re-opened."""

from __future__ import annotations

import hashlib
import json
import socket
import time

import pytest
from daemon_peers import Peer, mavlink, start, stop, wait_for

from conftest import free_tcp_port, free_udp_port

pytestmark = [pytest.mark.integration, pytest.mark.realtime]
KEY = "mavguard-test-passphrase"


def _vehicle_tick(veh, k):
    veh.send(veh.codec.heartbeat_encode(2, 12, 128, 6 << 16, 4))
    veh.send(veh.codec.attitude_encode(10 * k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))


def test_signed_link_refuses_unsigned_and_badly_signed_setpoints_and_signs_what_it_sends(quadrotor_model_file, tmp_path):
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text(f"links:\n  out_keys: ['{KEY}']\nalarms:\n  min_interval_s: 0.0\n")
    p_master, p_out = free_udp_port(), free_udp_port()
    veh = Peer(1, 1, bind_port=p_master)
    guard = start(["-m", "mavguard.cli", "run", "--master", f"udpout:127.0.0.1:{p_master}", "--out", f"udpin:127.0.0.1:{p_out}",
                   "--model", str(quadrotor_model_file), "--config", str(cfg)])
    secret = hashlib.sha256(KEY.encode()).digest()
    signed = Peer(255, 190, ("127.0.0.1", p_out), key=secret)
    unsigned = Peer(255, 191, ("127.0.0.1", p_out))
    forged = Peer(255, 192, ("127.0.0.1", p_out), key=hashlib.sha256(b"not the key").digest())
    try:
        wait_for(veh, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191, 30.0)
        for k in range(5):
            _vehicle_tick(veh, k)
        wait_for(signed, lambda m: m.get_type() == "ATTITUDE", 30.0,
                 keepalive=lambda: (signed.send(signed.codec.heartbeat_encode(18, 8, 0, 0, 4)), _vehicle_tick(veh, 6)))
        got, texts = {}, []
        for k in range(20):
            _vehicle_tick(veh, 10 + k)
            for peer, tag in ((signed, 1), (unsigned, 2), (forged, 3)):
                peer.send(peer.codec.set_attitude_target_encode(tag, 1, 1, 128, [1, 0, 0, 0], 0.2, 0.0, 0.0, 0.5))
            time.sleep(0.02)
            for m in veh.poll(0.0):
                if m.get_type() == "SET_ATTITUDE_TARGET":
                    got.setdefault(m.time_boot_ms, (m.get_srcSystem(), m.get_srcComponent()))
            texts += [m.text for m in signed.poll(0.0) if m.get_type() == "STATUSTEXT"]
        texts += [m.text for m in signed.poll(0.3) if m.get_type() == "STATUSTEXT"]
    finally:
        code, err = stop(guard)
        for p in (veh, signed, unsigned, forged):
            p.close()
    assert code == 0, err
    assert got == {1: (255, 190)}  # only the signed setpoint reached the vehicle, unchanged
    # the signed client verified these: mavguard signs what it sends on a signed link
    assert any("unsigned setpoint refused" in t for t in texts)
    assert any("bad signature setpoint refused" in t for t in texts)
    assert signed.rx.signing.goodsig_count > 0 and signed.rx.signing.badsig_count == 0


@pytest.mark.parametrize("busy_poll", [0.0, 0.05], ids=["select", "busy poll"])
def test_a_dropped_flight_controller_link_is_reopened_after_the_backoff(quadrotor_model_file, tmp_path, busy_poll):
    cfg, log = tmp_path / "daemon.yaml", tmp_path / "decisions.jsonl"
    cfg.write_text(f"links:\n  reopen_delay_s: 0.2\n  reopen_max_s: 0.5\n  busy_poll_s: {busy_poll}\n")
    port, p_out = free_tcp_port(), free_udp_port()
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", port))
    server.listen(2)
    server.settimeout(30.0)
    guard = start(["-m", "mavguard.cli", "run", "--master", f"tcp:127.0.0.1:{port}", "--out", f"udpin:127.0.0.1:{p_out}",
                   "--model", str(quadrotor_model_file), "--config", str(cfg), "--log", str(log)])
    gcs = Peer(255, 190, ("127.0.0.1", p_out))
    codec = mavlink.MAVLink(None, 1, 1)
    try:
        first, _ = server.accept()
        first.close()  # the flight controller drops the link
        second, _ = server.accept()  # mavguard comes back (socket.timeout only if it never does)
        second.sendall(codec.heartbeat_encode(2, 12, 0, 0, 4).pack(codec))
        seen = wait_for(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 30.0,
                        keepalive=lambda: (gcs.send(gcs.codec.heartbeat_encode(6, 8, 0, 0, 4)),
                                           second.sendall(codec.heartbeat_encode(2, 12, 0, 0, 4).pack(codec))))
        second.close()
    finally:
        code, err = stop(guard)
        server.close()
        gcs.close()
    assert code == 0, err
    assert seen[-1].get_srcSystem() == 1  # telemetry flows again through the re-opened link
    records = [json.loads(line) for line in log.read_text().splitlines()]
    (dropped_s, dropped), (reopened_s, reopened) = [(r["t_s"], r["text"]) for r in records
                                                    if r["event"] == "alarm" and r["text"].startswith("MG master link")][:2]
    assert "dropped" in dropped and "re-opened" in reopened
    assert reopened_s - dropped_s >= 0.2 - 1e-5  # links.reopen_delay_s, on the daemon's clock
    assert records[-1]["links"]["master"]["opens"] >= 2 and records[-1]["links"]["master"]["failures"] >= 1
