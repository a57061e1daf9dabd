"""Security, each case a test: with MAVLink 2 signing on the offboard link, unsigned, badly signed,
replayed, old-timestamp, link-id-tampered and MAVLink 1 setpoints are refused; senders not on the
allow-list are refused; a model file changed by a byte, or trained for another constraint set, is
refused at start-up; nothing evaluates code from a config or a model file."""

from __future__ import annotations

import hashlib
import struct
import subprocess
import sys
from dataclasses import replace

import pytest
from daemon_peers import ROOT, Peer

from mavguard.config import DaemonConfig, load
from mavguard.errors import ConfigError, ModelFileError
from mavguard.frames import mavlink1
from mavguard.model import EnvelopeModel, load_model, save_model
from mavguard.signing import initial_timestamp

from .rig import Rig, setpoint

pytestmark = [pytest.mark.integration, pytest.mark.realtime]
KEY = "reliability-suite-passphrase"
SECRET = hashlib.sha256(KEY.encode()).digest()
ATTACKS = ("unsigned", "bad_signature", "replayed", "old_timestamp", "tampered_link_id", "mavlink1")


def _attack(rig, kind: str, captured: bytes) -> bytes:
    """The bytes of a 3.5 rad/s roll setpoint as the attack ``kind`` sends it."""
    if kind == "replayed":
        return captured
    if kind == "tampered_link_id":
        frame = bytearray(captured)
        frame[-13] ^= 0x5A  # the link id of the signature block
        return bytes(frame)
    if kind == "mavlink1":
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        codec = mavlink.MAVLink(None, 255, 190)
        msg = setpoint(codec, 666, (3.5, 0.0, 0.0))
        msg.pack(codec)  # fills its payload
        return mavlink1(msg, 255, 190)
    peer = Peer(255, 190, key={"unsigned": None, "bad_signature": hashlib.sha256(b"not the key").digest(),
                               "old_timestamp": SECRET}[kind])
    try:
        if kind == "old_timestamp":  # a new stream two minutes in the past (pymavlink allows one)
            peer.codec.signing.timestamp = initial_timestamp() - 120 * 100_000
        return setpoint(peer.codec, 666, (3.5, 0.0, 0.0)).pack(peer.codec)
    finally:
        peer.close()


@pytest.mark.parametrize("kind", ATTACKS)
def test_a_signed_link_refuses_the_setpoint(quadrotor_model, tmp_path, kind):
    rig = Rig(quadrotor_model, tmp_path, client_key=SECRET, out_keys=[KEY])
    try:
        rig.telemetry()
        captured = rig.send(setpoint(rig.client.codec, 665, (3.5, 0.0, 0.0)))  # signed: decided (replaced)
        rig.pump()
        before = dict(rig.monitor.counters)
        n_vehicle = len(rig.setpoints_at_vehicle())
        rig.raw(_attack(rig, kind, captured))
        rig.pump()
        after = rig.monitor.counters
        assert len(rig.setpoints_at_vehicle()) == n_vehicle  # nothing went out for it
        assert after["signing_rejected"] == before["signing_rejected"] + 1
        rig.send(setpoint(rig.client.codec, 667, (0.1, 0.0, 0.0)))  # the signed sender still gets through
        rig.pump()
        assert [m.time_boot_ms for m in rig.setpoints_at_vehicle()][n_vehicle:] == [667]
    finally:
        rig.close()


@pytest.mark.parametrize("unchecked", ["fallback", "drop"])
def test_senders_not_on_the_allow_list_are_refused(quadrotor_model, tmp_path, unchecked):
    """Their request never reaches the vehicle: it gets the level fallback, or nothing (``unchecked: drop``)."""
    cfg = DaemonConfig()
    cfg = replace(cfg, filter=replace(cfg.filter, allow_senders=["255:190"], unchecked=unchecked))
    rig = Rig(quadrotor_model, tmp_path, cfg)
    stranger = Peer(255, 191, rig.client.addr)
    try:
        rig.telemetry()
        rig.send(setpoint(stranger.codec, 700, (0.1, 0.0, 0.0)), stranger)
        rig.pump()
        rig.send(setpoint(rig.client.codec, 701, (0.1, 0.0, 0.0)))
        rig.pump()
        decisions = rig.decisions()
        got = {m.time_boot_ms: m for m in rig.setpoints_at_vehicle()}
    finally:
        stranger.close()
        rig.close()
    assert [(d["reason"], d["sender"]) for d in decisions] == [("sender", "255:191"), ("certified", "255:190")]
    assert decisions[0]["action"] == unchecked
    if unchecked == "drop":
        assert 700 not in got
    else:  # zero rates and a level attitude, not the stranger's 0.1 rad/s
        assert got[700].body_roll_rate == 0.0 and got[700].type_mask & 128 == 0
    assert got[701].body_roll_rate == pytest.approx(0.1)


def _run(model_path, tmp_path, config_text: str | None = None):
    args = [sys.executable, "-m", "mavguard.cli", "run", "--master", "udpout:127.0.0.1:9", "--out", "udpin:127.0.0.1:0",
            "--model", str(model_path)]
    if config_text is not None:
        cfg = tmp_path / "daemon.yaml"
        cfg.write_text(config_text)
        args += ["--config", str(cfg)]
    return subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_a_model_trained_for_another_constraint_set_is_refused_at_start_up(quadrotor_model, tmp_path):
    description, arrays = quadrotor_model.to_parts()
    description["envelope"]["limits"][0]["value"] = 4.0  # p <= 4 in place of 3.5: a well-formed, checksummed file
    other = save_model(EnvelopeModel.from_parts(description, arrays, "other"), tmp_path / "other.mgm")
    assert load_model(other).envelope.limits[0].value == 4.0
    from pathlib import Path

    proc = _run(other, tmp_path, (Path(ROOT) / "config" / "daemon.yaml").read_text())  # the shipped limits
    assert proc.returncode == 2
    assert "trained for the limits p <= 4" in proc.stderr and "the daemon is set for p <= 3.5" in proc.stderr


def test_a_model_file_with_a_changed_byte_is_refused_at_start_up(quadrotor_model_file, tmp_path):
    data = bytearray(quadrotor_model_file.read_bytes())
    data[len(data) // 2] ^= 0x01
    bad = tmp_path / "changed.mgm"
    bad.write_bytes(bytes(data))
    proc = _run(bad, tmp_path)
    assert proc.returncode == 2 and "altered or damaged" in proc.stderr


def test_nothing_evaluates_code_from_a_config_file(tmp_path):
    marker = tmp_path / "pwned"
    for text in (f"filter: !!python/object/apply:os.system ['touch {marker}']\n",
                 f"filter:\n  seed: !!python/object/apply:os.system ['touch {marker}']\n",
                 f"!!python/object/new:os.system ['touch {marker}']\n"):
        path = tmp_path / "evil.yaml"
        path.write_text(text)
        with pytest.raises(ConfigError):
            load(DaemonConfig, path)
    assert not marker.exists()


def test_nothing_evaluates_code_from_a_model_file(tmp_path):
    import pickle

    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            import os

            return os.system, (f"touch {marker}",)

    payloads = [pickle.dumps(Evil()), b"MVGMODEL" + struct.pack("<H", 1) + pickle.dumps(Evil())]
    header = b'{"__metadata__":{"format":"mavguard-model","format_version":"2"},"x":{"dtype":"O","shape":[1],"data_offsets":[0,%d]}}'
    body = pickle.dumps(Evil())
    h = header % len(body)
    h += b" " * (-len(h) % 8)
    payloads.append(struct.pack("<Q", len(h)) + h + body)
    for i, data in enumerate(payloads):
        path = tmp_path / f"evil{i}.mgm"
        path.write_bytes(data)
        with pytest.raises(ModelFileError):
            load_model(path)
    assert not marker.exists()


def test_filter_limits_must_each_name_a_qoi_kind_and_value(quadrotor_model):
    from mavguard.monitor import Monitor, MonitorSettings

    cfg = DaemonConfig()
    with pytest.raises(ConfigError, match=r"filter.limits\[0\]"):
        Monitor(quadrotor_model, MonitorSettings(filter=replace(cfg.filter, limits=[{"qoi": "p", "kind": "max"}])))
    Monitor(quadrotor_model, MonitorSettings(filter=replace(cfg.filter, limits=[lim.as_dict() for lim in quadrotor_model.envelope.limits])))
