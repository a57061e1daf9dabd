"""``mavguard-sim``: the mocked MAVLink quadrotor. Parses flags, builds, runs, maps errors."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Sequence

from sitl_mock.errors import SimError
from sitl_mock.scenario import Scenario, load_scenario
from sitl_mock.server import LockstepRunner, RealtimeServer
from sitl_mock.simulation import Simulation
from sitl_mock.tlog import TlogWriter
from sitl_mock.transport import open_link, parse_connection
from sitl_mock.truth import TruthWriter

DESCRIPTION = """\
A mocked MAVLink 2 quadrotor for testing mavguard and other ground/offboard software.

It behaves like a small autopilot (PX4- or ArduPilot-flavoured, chosen in the scenario):
HEARTBEAT at 1 Hz, ATTITUDE at the scenario's rate (50-250 Hz), ATTITUDE_TARGET, SYS_STATUS,
RC_CHANNELS from a scripted pilot; it arms and changes mode on COMMAND_LONG
(MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE) and SET_MODE with a COMMAND_ACK, and flies
SET_ATTITUDE_TARGET body rates in OFFBOARD (PX4) or GUIDED (ArduPilot), levelling when the
setpoints stop. Sensor noise and faults (extra noise, bias, drift, stuck, dropout, spoofed
messages from another system id) come from the seeded scenario.
"""

EPILOG = """\
connection strings (as pymavlink and MAVProxy):
  udpout:HOST:PORT   send to HOST:PORT (e.g. a ground station on udpin), reply to anyone
  udpin:HOST:PORT    listen; send to whoever talks to us (PORT 0 picks a free port)
  tcpin:HOST:PORT    listen for one TCP client
  tcp:HOST:PORT      connect to a TCP server (retried every second)

vehicle:
  System/component id 1/1 unless the scenario says otherwise. Modes: px4 STABILIZED, ACRO,
  OFFBOARD, MANUAL; ardupilot STABILIZE, ACRO, GUIDED. PX4 refuses OFFBOARD (TEMPORARILY_REJECTED)
  until SET_ATTITUDE_TARGET is streaming, as PX4 does; the vehicle levels after
  offboard_timeout_s without setpoints. Sensor faults change what is reported, not the flight.
  (MAVProxy 1.8's "mode NAME" fails for PX4 inside MAVProxy; it works for the ardupilot flavour.)

time:
  By default the simulator runs in real time until --duration or SIGINT/SIGTERM.
  --lockstep runs the virtual clock as fast as possible for --duration (or the scenario's
  duration_s); --connect is then optional. Its outputs (--record, --truth) depend only on the
  scenario and the seed, unless something sends it messages.

outputs:
  --truth FILE   JSON lines of the ground truth: true and measured state at every ATTITUDE
                 sample, every setpoint received, faults, arming, modes (schema:
                 python -c 'import sitl_mock.truth as t; print(t.__doc__)')
  --record FILE  a .tlog of everything sent to a peer (readable by mavlogdump.py, MAVProxy, QGC)

examples:
  mavguard-sim --connect udpout:127.0.0.1:14550 --scenario config/scenarios/nominal.yaml
  mavproxy.py --master=udpin:127.0.0.1:14550        (in another terminal; then: arm throttle)
  mavguard-sim --lockstep --duration 30 --scenario config/scenarios/all_faults.yaml \\
      --seed 7 --truth truth.jsonl --record run.tlog

exit status: 0 on a clean stop (duration, SIGINT, SIGTERM); 2 for a bad flag, connection
string or scenario (the message names the key and what is allowed); 1 if a socket or file
cannot be opened.
"""


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds, got {text!r}") from None
    if not value > 0 or value != value or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mavguard-sim", description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--connect", metavar="CONN",
                        help="link to serve, e.g. udpout:127.0.0.1:14550 (required in real time)")
    parser.add_argument("--scenario", metavar="FILE",
                        help="scenario YAML (see config/scenarios/); default: noise only, PX4")
    parser.add_argument("--seed", type=_seed, metavar="S",
                        help="seed of all randomness (overrides the scenario's seed)")
    parser.add_argument("--lockstep", action="store_true",
                        help="run on a virtual clock as fast as possible (needs a duration)")
    parser.add_argument("--duration", type=_positive, metavar="S",
                        help="stop after S simulated seconds (overrides duration_s)")
    parser.add_argument("--truth", metavar="FILE",
                        help="write the ground truth as JSON lines (overrides the scenario)")
    parser.add_argument("--record", metavar="FILE.tlog",
                        help="write every packet sent as a telemetry log")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="do not print the start and stop lines on stderr")
    return parser


def _fail(message: str, code: int) -> int:
    print(f"mavguard-sim: error: {message}", file=sys.stderr, flush=True)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        endpoint = parse_connection(args.connect) if args.connect else None
        scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    except SimError as exc:
        return _fail(str(exc), 2)
    if endpoint is None and not args.lockstep:
        return _fail("--connect CONN is required unless --lockstep is given", 2)
    duration_s = args.duration if args.duration is not None else scenario.duration_s
    if args.lockstep and duration_s is None:
        return _fail("--lockstep needs --duration S (or duration_s in the scenario)", 2)
    truth_path = args.truth or scenario.truth
    opened: list = []
    try:
        truth = TruthWriter(truth_path, None if args.lockstep else time.time) if truth_path else None
        opened.append(truth)
        tlog = TlogWriter(args.record) if args.record else None
        opened.append(tlog)
        link = open_link(endpoint) if endpoint is not None else None
        opened.append(link)
    except OSError as exc:
        for thing in opened:
            if thing is not None:
                thing.close()
        what = getattr(exc, "filename", None) or (str(endpoint) if endpoint else "")
        return _fail(f"cannot open {what}: {exc.strerror or exc}", 1)
    simulation = Simulation(scenario, seed=args.seed, record=truth, lockstep=args.lockstep)
    runner_cls = LockstepRunner if args.lockstep else RealtimeServer
    runner = runner_cls(simulation, link=link, tlog=tlog, duration_s=duration_s)
    if not args.quiet:
        where = link.describe() if link is not None else "no link"
        clock = "lockstep" if args.lockstep else "real time"
        v = scenario.vehicle
        print(f"mavguard-sim: {v.autopilot} quadrotor {v.sysid}/{v.compid}, scenario "
              f"{scenario.name}, seed {simulation.seed}, {clock} on {where}",
              file=sys.stderr, flush=True)
    try:
        with runner.handle_signals():
            reason = runner.run()
    finally:
        for thing in opened:
            if thing is not None:
                thing.close()
    if not args.quiet:
        print(f"mavguard-sim: stopped ({reason}) at t={simulation.t_s:.3f} s, "
              f"{simulation.counts['sent']} messages sent, {simulation.counts['received']} "
              "received", file=sys.stderr, flush=True)
    return 0
