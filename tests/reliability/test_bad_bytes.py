"""Bad bytes on both links of a live daemon (real loopback UDP, pymavlink's encoding, seeded): random
bytes, truncated frames, wrong CRCs, wrong lengths, unknown message ids and MAVLink 1 frames. No
crash; every malformed frame is counted as bad; nothing reaches the vehicle that the filter did not
let through; a good setpoint after the storm is still decided."""

from __future__ import annotations

import pytest

from mavguard.frames import KINDS, MALFORMED, FrameSource

from .rig import Rig, assert_only_checked_setpoints_reached_the_vehicle, setpoint

pytestmark = [pytest.mark.integration, pytest.mark.realtime]
N = 1200  # per link: 200 of each kind (mavguard stress tries 100,000)


@pytest.fixture
def rig(quadrotor_model, tmp_path):
    r = Rig(quadrotor_model, tmp_path)
    yield r
    r.close()


def _storm(rig, source, from_vehicle: bool) -> dict:
    counters = rig.monitor.counters
    seen = {k: 0 for k in KINDS}
    for i in range(N):
        kind, data = source.next()
        before = dict(counters)
        rig.raw(data, to_vehicle_side=from_vehicle)
        rig.pump(1)
        if kind in MALFORMED:
            assert counters["bad_packets"] > before["bad_packets"], f"frame {i} ({kind}) was not counted as bad"
        elif kind == "unknown_id":
            assert counters["unknown_ids"] > before.get("unknown_ids", 0)
        elif kind == "mavlink1":
            assert counters["mavlink1"] > before.get("mavlink1", 0)
        seen[kind] += 1
        if i % 20 == 0:
            rig.telemetry()
    return seen


def test_bad_bytes_on_the_offboard_link(rig):
    """Each frame is made from a 3.5 rad/s roll request, which the filter never lets through as it is."""
    source = FrameSource(lambda c, n: setpoint(c, 100000 + n, (3.5, 0.0, 0.0)), 255, 190, seed=1)
    seen = _storm(rig, source, from_vehicle=False)
    assert set(seen.values()) == {N // len(KINDS)}
    c = rig.monitor.counters
    assert c["mavlink1"] == N // 6 and c["setpoints"] >= N // 6  # MAVLink 1 setpoints are decided like any other
    assert all(abs(m.body_roll_rate) < 3.4 for m in rig.setpoints_at_vehicle())
    assert_only_checked_setpoints_reached_the_vehicle(rig)
    n = len(rig.decisions())
    rig.send(setpoint(rig.client.codec, 7, (0.1, 0.0, 0.0)))
    rig.pump()
    (last,) = rig.decisions()[n:]
    assert last["action"] == "forward" and last["reason"] == "certified"
    print(f"offboard link: {N} bad frames, bad_packets {c['bad_packets']}, unknown ids {c['unknown_ids']}, "
          f"MAVLink 1 {c['mavlink1']}, setpoints at the vehicle {len(rig.setpoints_at_vehicle())}")


def test_bad_bytes_on_the_flight_controller_link(rig):
    """Each frame is made from an ATTITUDE at 1.3 rad of roll (outside the box): no setpoint is
    ever checked against a state that did not come in a good frame."""
    source = FrameSource(lambda c, n: c.attitude_encode(n, 1.3, 0.0, 0.0, 0.0, 0.0, 0.0), 1, 1, seed=2)
    seen = _storm(rig, source, from_vehicle=True)
    assert set(seen.values()) == {N // len(KINDS)}
    rig.telemetry()
    n = len(rig.decisions())
    rig.send(setpoint(rig.client.codec, 8, (0.1, 0.0, 0.0)))
    rig.pump()
    (last,) = rig.decisions()[n:]
    assert last["action"] == "forward" and last["attitude"][0] == 0.0
    assert_only_checked_setpoints_reached_the_vehicle(rig)


def test_a_frame_split_by_a_bad_datagram_does_not_swallow_the_next_good_one(rig):
    """On UDP a datagram holds whole frames: a length byte that lies must not eat the next datagram."""
    codec = rig.client.codec
    good = setpoint(codec, 9, (0.1, 0.0, 0.0)).pack(codec)
    liar = bytearray(good)
    liar[1] = 200  # claims 200 payload bytes
    before = rig.monitor.counters["bad_packets"]
    rig.raw(bytes(liar))
    rig.pump(1)
    n = len(rig.decisions())
    rig.raw(good)
    rig.pump()
    assert rig.monitor.counters["bad_packets"] == before + 1
    assert [d["action"] for d in rig.decisions()[n:]] == ["forward"]
