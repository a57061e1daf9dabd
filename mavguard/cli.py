"""``mavguard``: the command line. It parses, builds the config, runs, and maps errors to exits.

    mavguard run --master CONN --out CONN [--out CONN ...] --model MODEL [--config FILE] [--log FILE]
    mavguard bench --model MODEL [--json]
    mavguard replay LOG [LOG ...] --model MODEL [--config FILE] [--out DIR] [--json] [--bench]
    mavguard stress --model MODEL [--minutes M] [--frames N] [--json]

Exit status: 0 on a clean stop (SIGTERM/SIGINT), 2 for a bad flag, config, model or connection
string (one line on stderr saying what to change), 1 when a link cannot be opened.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Sequence

from .errors import ConfigError, LinkError, MavguardError, ModelFileError

EPILOG = """\
connection strings (as pymavlink and MAVProxy):
  udpin:HOST:PORT     listen (udp: is the same); reply to every peer heard from
  udpout:HOST:PORT    send to HOST:PORT
  tcp:HOST:PORT       connect to a TCP server;  tcpin:HOST:PORT  accept one client
  /dev/ttyACM0,921600 a serial port and its baud rate (serial:/dev/ttyACM0:921600 works too)

example:
  mavguard run --master /dev/ttyACM0,921600 --out udpin:0.0.0.0:14540 \\
      --out udpout:192.168.1.10:14550 --model models/quadrotor.mgm --config config/daemon.yaml
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mavguard", description="A learned safe-flight-envelope filter between a "
                                "MAVLink flight controller and offboard software.", epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="the in-line daemon", epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("--master", required=True, metavar="CONN", help="the flight controller's link")
    run.add_argument("--out", required=True, action="append", metavar="CONN", help="an offboard link (repeat for more)")
    run.add_argument("--model", required=True, help="model file written by mavguard-train fit")
    run.add_argument("--config", help="daemon YAML (config/daemon.yaml documents every key)")
    run.add_argument("--log", metavar="FILE", help="decision log (JSON lines); overrides log.decision_log")
    run.add_argument("--quiet", action="store_true", help="no start-up line on stderr")
    bench = sub.add_parser("bench", help="decision latency of the filter and detector, added latency over UDP")
    bench.add_argument("--model", required=True)
    bench.add_argument("--config", help="daemon YAML")
    bench.add_argument("--json", action="store_true", help="one JSON document on stdout")
    bench.add_argument("--requests", type=int, default=2000, help="setpoints per measurement (default 2000)")
    bench.add_argument("--seed", type=int, default=0)
    replay = sub.add_parser("replay", help="the monitor over .tlog or DataFlash .bin/.log files, with a report")
    replay.add_argument("log", nargs="+", help=".tlog (MAVLink telemetry) or .bin/.log (ArduPilot DataFlash)")
    replay.add_argument("--model", required=True)
    replay.add_argument("--config", help="daemon YAML (the run's own, to decide as it did)")
    replay.add_argument("--out", metavar="DIR", help="write report.json, timeline.csv/.png, decisions.jsonl "
                        "(DIR/LOGNAME/ for each of several logs, and an index)")
    replay.add_argument("--json", action="store_true", help="one JSON document on stdout")
    replay.add_argument("--bench", action="store_true", help="time a bare pymavlink parse and the replay of each log")
    stress = sub.add_parser("stress", help="the reliability suite at scale against live daemons: bad bytes, faults, "
                            "security, the held request at the box edge, a soak")
    stress.add_argument("--model", required=True)
    stress.add_argument("--minutes", type=float, default=1.0, help="soak length (default 1; 0 = no soak)")
    stress.add_argument("--frames", type=int, default=100_000, help="bad frames per link (default 100,000)")
    stress.add_argument("--json", action="store_true", help="one JSON document on stdout")
    return p


def _one_blas_thread():
    """The filter's matrices are small (tens of rows by hundreds of support vectors): waking a second
    BLAS thread costs more than it saves, and the other cores belong to the companion software."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def _load(args, connections=()):
    """Config, then connection strings, then the model: the cheap checks fail first."""
    from .config import DaemonConfig, load
    from .link import parse_connection
    from .model import load_model
    from .monitor import Monitor, MonitorSettings

    config = load(DaemonConfig, args.config) if args.config else DaemonConfig()
    for conn in connections:
        parse_connection(conn, config.links.baud)
    model = load_model(args.model)
    return config, model, Monitor(model, MonitorSettings.of(config))


def cmd_run(args) -> int:
    from .serve import serve

    config, model, monitor = _load(args, [args.master, *args.out])

    def started():
        if not args.quiet:
            print(f"mavguard: filtering {args.master} -> {', '.join(args.out)} with {args.model}", file=sys.stderr, flush=True)
            for note in monitor.notes:
                print(f"mavguard: note: {note}", file=sys.stderr, flush=True)

    _one_blas_thread()
    serve(monitor, config, args.master, args.out, decision_log=args.log, on_open=started)
    c = monitor.counters
    if not args.quiet:
        print(f"mavguard: stopped; setpoints {c['setpoints']}: forwarded {c['forwarded']}, replaced {c['replaced']}, "
              f"fallback {c['fallback']}, dropped {c['dropped']}; alarms {c['alarms']}", file=sys.stderr)
    return 0


def cmd_bench(args) -> int:
    from .bench import format_report, run_bench

    config, model, _ = _load(args)
    _one_blas_thread()  # as `mavguard run` (its proxy children get OPENBLAS_NUM_THREADS=1)
    report = run_bench(model, config, args.model, n=args.requests, seed=args.seed, config_path=args.config)
    print(json.dumps(report) if args.json else format_report(report))
    return 0


def cmd_replay(args) -> int:
    from pathlib import Path

    from .config import DaemonConfig, load
    from .errors import LogError
    from .model import load_model
    from .replay import replay_log
    from .replay_bench import bench_replay
    from .report import document, summary, write_index, write_report

    config = load(DaemonConfig, args.config) if args.config else DaemonConfig()
    model = load_model(args.model)
    _one_blas_thread()
    docs, failed = [], 0
    for path in args.log:
        try:
            if args.bench:
                docs.append(bench_replay(path, model, config))
                continue
            result = replay_log(path, model, config)
        except LogError as exc:
            print(f"mavguard replay: {exc}", file=sys.stderr)
            failed += 1
            continue
        if args.out:
            folder = Path(args.out) if len(args.log) == 1 else Path(args.out) / Path(path).stem
            doc = write_report(result, folder)
        else:
            doc = document(result)
        docs.append(doc)
        if not args.json:
            print(summary(doc) + "\n", flush=True)
    if args.bench and not args.json:
        for b in docs:
            print(f"{b['log']}: {b['bytes'] / 1e6:.2f} MB, {b['messages']} messages; bare pymavlink parse {b['parse_s']:.3f} s "
                  f"({b['parse_mb_s']:.2f} MB/s), whole replay {b['replay_s']:.3f} s ({b['replay_mb_s']:.2f} MB/s): "
                  f"{b['ratio']:.2f}x the parse's rate ({b['ratio_after_build']:.2f}x without building the Monitor, "
                  f"{b['monitor_build_s']:.3f} s); of it, reading {b['read_s']:.3f} s, the Monitor and the report the rest")
    if args.out and len(args.log) > 1 and not args.bench and docs:
        index = write_index(docs, args.out)
        if not args.json:
            print(f"mavguard replay: {len(docs)} reports, index in {index}")
    if args.json:
        print(json.dumps(docs[0] if len(args.log) == 1 and docs else {"reports": docs}))
    return 2 if failed else 0


def cmd_stress(args) -> int:
    from .model import load_model
    from .stress_run import main_report

    load_model(args.model)  # a bad model file is a usage error here, not in a child daemon
    return main_report(args)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    handler = {"run": cmd_run, "bench": cmd_bench, "replay": cmd_replay, "stress": cmd_stress}[args.command]
    code = _dispatch(handler, args)
    if argv is None and args.command == "run":
        # the daemon has drained: log closed, links closed. The interpreter's own teardown (torch's
        # above all) takes most of a second, so a stop on SIGTERM ends the process here instead.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _dispatch(handler, args) -> int:
    try:
        return handler(args)
    except (ConfigError, ModelFileError) as exc:
        print(f"mavguard {args.command}: {exc}", file=sys.stderr)
        return 2
    except LinkError as exc:  # a malformed string is a usage error (2); a link that cannot be opened is 1
        print(f"mavguard {args.command}: {exc}", file=sys.stderr)
        return 1 if exc.problem.startswith("cannot open") else 2
    except MavguardError as exc:
        print(f"mavguard {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
