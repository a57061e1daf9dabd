"""Replay against the live daemon: a real-time sitl_mock flight through ``mavguard run`` over UDP,
recorded by the simulator (``--record``), replays to the decisions and alarms the daemon logged.

What is compared, and why this way: the daemon decides on its own clock (``time.monotonic``) and
in the order its sockets deliver; the simulator's .tlog stamps each packet with the UNIX time it
was sent, and the companion (this test) stamps each setpoint it sends with the UNIX time too. The
merged .tlog (the simulator's record and the companion's setpoints, by time) is what a recorder on
the companion's link would hold. The companion answers every second ATTITUDE the daemon forwards
(on a 20 ms timer while none comes), so each setpoint reaches the daemon after that sample and ~10 ms
before the next, in the log as on the link: the two links' relative order, which the stamps cannot
pin down to the millisecond, is then the same on both sides. Setpoints come from one sender over
loopback, so the k-th decision of replay is the k-th of the daemon; they must agree in action and
reason, except a setpoint within ``ORDER_S`` of an ATTITUDE in the log or within ``EDGE_S`` of the
attitude age limit on both sides (either may fall on either side). Alarms must be the
same kinds in the same order, at the same times within ``ALARM_TOL_S`` once the daemon's clock is
mapped to the log's (the median offset of the matched decisions): the daemon runs its time checks
on every turn of its loop and replay at every message here (``tick_s = 0``), and a message reaches
the daemon a few milliseconds after it was stamped; 0.1 s is five setpoint periods, far below the
0.5 s and more that separates the flight's alarms.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from daemon_peers import fly_live, stop, wait_for
from test_flightlog import raw_tlog, write_tlog

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.realtime]
DATA = Path(__file__).parent / "data" / "daemon"
ALARM_TOL_S = 0.1
MAX_AGE_S = 0.2  # filter.max_attitude_age_s, the default
EDGE_S = 0.02
ORDER_S = 0.002
UNSAFE = (3.8, 0.0, 0.3)
CONFIG = """\
detector:
  calibration_inputs: 250
alarms:
  min_interval_s: 0.3
log:
  decision_log: {log}
"""


def _fly(model_file, tmp: Path, until_s: float = 17.0):
    log, cfg, rec = tmp / "decisions.jsonl", tmp / "daemon.yaml", tmp / "vehicle.tlog"
    cfg.write_text(CONFIG.format(log=log))
    guard, sim, client = fly_live(["--model", str(model_file), "--config", str(cfg)], DATA / "live_flight.yaml",
                                  ["--record", str(rec)])
    sent, sim_t, vehicle = [], [0.0, time.monotonic()], {"armed": False, "mode": 0}

    def pump(timeout=0.0):
        n = 0
        for msg in client.poll(timeout):
            if msg.get_type() == "ATTITUDE":
                sim_t[:] = [msg.time_boot_ms / 1000.0, time.monotonic()]
                n += 1
            elif msg.get_type() == "HEARTBEAT" and (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1):
                vehicle.update(armed=bool(msg.base_mode & 128), mode=(msg.custom_mode >> 16) & 0xFF)
        return n

    def setpoint(tag, rates):
        msg = client.codec.set_attitude_target_encode(tag, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], *rates, 0.5)
        stamp = time.time()
        sent.append((stamp, client.send(msg)))

    try:
        hb = lambda: client.send(client.codec.heartbeat_encode(18, 8, 0, 0, 4))  # noqa: E731
        wait_for(client, lambda m: m.get_type() == "ATTITUDE", 30.0, keepalive=hb)
        tag, next_hb, next_cmd, unsafe_done, seen, next_timer = 1, 0.0, time.monotonic() + 0.3, 0, 0, 0.0
        while True:
            seen += pump(0.005)
            t = sim_t[0] + (time.monotonic() - sim_t[1])
            if t >= until_s:
                break
            if time.monotonic() >= next_hb:
                hb()
                next_hb = time.monotonic() + 0.5
            if time.monotonic() >= next_cmd:
                next_cmd = time.monotonic() + 0.3
                if not vehicle["armed"]:
                    client.send(client.codec.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
                elif vehicle["mode"] != 6:
                    client.send(client.codec.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
            rates = (0.15 * math.sin(2 * math.pi * t / 4), 0.1 * math.cos(2 * math.pi * t / 4), 0.0)
            # a setpoint right after every second ATTITUDE the daemon forwarded (so the daemon and the
            # log agree on which sample came first: the next one is ~10 ms away), or every 20 ms
            # while no ATTITUDE comes (the dropout)
            if seen >= 2 or (time.monotonic() - sim_t[1] > 0.05 and time.monotonic() >= next_timer):
                seen, next_timer = 0, time.monotonic() + 0.02
                if unsafe_done < 3 and t >= 6.0 + unsafe_done:  # three unsafe requests, 1 s apart
                    rates, unsafe_done = UNSAFE, unsafe_done + 1
                setpoint(tag, rates)
                tag += 1
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            pump(0.05)
        code, err = stop(guard)
    finally:
        if guard.poll() is None:
            stop(guard)
        stop(sim)
        client.close()
    assert code == 0, err
    merged = sorted([*raw_tlog(rec), *sent], key=lambda r: r[0])
    path = tmp / "flight.tlog"
    write_tlog(path, merged)
    return path, [json.loads(line) for line in log.read_text().splitlines() if line.strip()], cfg


def test_replay_of_a_live_flight_gives_the_daemons_decisions_and_alarms(quadrotor_model, quadrotor_model_file, tmp_path):
    from mavguard.config import DaemonConfig, load
    from mavguard.replay import ReplaySettings, replay_log

    path, live, cfg = _fly(quadrotor_model_file, tmp_path)
    got = replay_log(path, quadrotor_model, load(DaemonConfig, cfg), ReplaySettings(tick_s=0.0))
    rep = [e.record() for e in got.events]
    live_dec = [r for r in live if r.get("event") == "decision"]
    rep_dec = [r for r in rep if r["event"] == "decision"]
    assert len(rep_dec) == len(live_dec) > 500
    diff = [(k, a["action"], a["reason"], b["action"], b["reason"]) for k, (a, b) in enumerate(zip(live_dec, rep_dec))
            if (a["action"], a["reason"]) != (b["action"], b["reason"])]
    actions = sorted({r["action"] for r in live_dec})
    offset = float(np.median([a["t_s"] - b["t_s"] for a, b in zip(live_dec, rep_dec)]))
    # the daemon's own "stopping" notice is about the daemon, not the flight: replay has none
    live_al = [(r["kind"], r["t_s"] - offset) for r in live if r.get("event") == "alarm" and r["kind"] != "info"]
    rep_al = [(r["kind"], r["t_s"]) for r in rep if r["event"] == "alarm"]
    print(f"{len(live_dec)} decisions {actions}, {len(diff)} differ {diff[:5]}; alarms live {[(k, round(t, 3)) for k, t in live_al]}, "
          f"replay {[(k, round(t, 3)) for k, t in rep_al]}")
    # a setpoint that came within EDGE_S of the attitude age limit may fall on either side of it: the
    # daemon measured the age on its clock at arrival, replay on the send stamps
    # daemon measured the age on its clock at arrival, replay on the send stamps; and one sent within
    # ORDER_S of an ATTITUDE may have reached the daemon on the other side of it
    att_t = got.samples["t_s"]
    near_att = lambda t: att_t.size > 0 and float(np.abs(att_t - t).min()) <= ORDER_S  # noqa: E731
    edge = [k for k, *_ in diff if near_att(rep_dec[k]["t_s"]) or ({live_dec[k]["reason"], rep_dec[k]["reason"]} & {"stale"}
            and all(abs(r.get("attitude_age_s", math.inf) - MAX_AGE_S) <= EDGE_S for r in (live_dec[k], rep_dec[k])))]
    print("on the edge of the attitude age:", [(live_dec[k], rep_dec[k]) for k in edge])
    assert [d for d in diff if d[0] not in edge] == [] and len(edge) <= 2
    assert "replace" in actions and "forward" in actions
    # per kind: the same alarms at the same times, each one within ALARM_TOL_S of one of the other
    # side's (two kinds raised within milliseconds, by a time check and by a message, may come out in
    # either order); an edge setpoint above adds or removes one "unchecked"
    by_kind = lambda alarms: {k: np.array([t for kk, t in alarms if kk == k]) for k in sorted({k for k, _ in alarms})}  # noqa: E731
    live_k, rep_k = by_kind(live_al), by_kind(rep_al)
    assert live_k.keys() == rep_k.keys()
    for k in live_k:
        assert abs(len(live_k[k]) - len(rep_k[k])) <= (len(edge) if k == "unchecked" else 0), k
    worst = max(float(np.abs(a[:, None] - b[None, :]).min(axis=1).max()) for k in live_k for a, b in
                ((live_k[k], rep_k[k]), (rep_k[k], live_k[k])))
    print(f"alarms by kind {({k: len(v) for k, v in live_k.items()})}, worst time difference {worst:.4f} s")
    faults = {"fault", "sensor", "tracking", "frozen"} & set(live_k)  # the gyro bias, by whichever check names it
    assert worst <= ALARM_TOL_S and faults and "stale" in live_k and "replaced" in live_k
