"""``mavguard`` on the command line: start-up errors are one line and a non-zero exit; bench JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from daemon_peers import start
from test_imports import imported_modules

import mavguard
from conftest import free_udp_port
from mavguard.cli import main

PACKAGE = Path(mavguard.__file__).parent

pytestmark = pytest.mark.integration  # the bench alone is realtime: it times the daemon on a real-time link


def _run(args, timeout=60):
    proc = start(["-m", "mavguard.cli", *args])
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def test_a_startup_error_in_a_real_process_is_one_line_and_exit_2(quadrotor_model_file):
    rc, _, err = _run(["run", "--master", "bogus:thing", "--out", f"udpin:127.0.0.1:{free_udp_port()}",
                       "--model", str(quadrotor_model_file)])
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("mavguard run: ") and "unknown scheme 'bogus'" in lines[0]


def _startup(capsys, args):
    code = main(["run", *args, "--quiet"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mavguard run: "), lines
    return code, lines[0]


@pytest.mark.parametrize("master, code, pattern", [
    ("udpout:127.0.0.1:notaport", 2, "is not a number"),
    ("udpin:127.0.0.1", 2, "HOST:PORT"),
    ("/dev/ttyNOPE0,57600", 1, "cannot open master link"),
])
def test_bad_connection_is_one_line_and_non_zero(capsys, quadrotor_model_file, master, code, pattern):
    got, line = _startup(capsys, ["--master", master, "--out", f"udpin:127.0.0.1:{free_udp_port()}",
                                  "--model", str(quadrotor_model_file)])
    assert got == code and pattern in line


def test_bad_model_and_bad_config_are_one_line_and_exit_2(capsys, tmp_path, quadrotor_model_file):
    junk = tmp_path / "junk.mgm"
    junk.write_bytes(b"not a model")
    links = ["--master", "udpout:127.0.0.1:9", "--out", f"udpin:127.0.0.1:{free_udp_port()}"]
    code, line = _startup(capsys, [*links, "--model", str(junk)])
    assert code == 2 and "not a mavguard model file" in line
    code, line = _startup(capsys, [*links, "--model", str(tmp_path / "missing.mgm")])
    assert code == 2 and "cannot read" in line
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text("filter:\n  candidates: 0\n")
    code, line = _startup(capsys, [*links, "--model", str(quadrotor_model_file), "--config", str(cfg)])
    assert code == 2 and "filter.candidates" in line and "1 .. 4096" in line


def test_the_cli_imports_the_bench_and_the_server_never_the_cli():
    cli = imported_modules((PACKAGE / "cli.py").read_text(), "mavguard.cli")
    assert {"mavguard.bench", "mavguard.serve"} <= cli
    for name in ("bench", "serve", "daemon"):
        assert "mavguard.cli" not in imported_modules((PACKAGE / f"{name}.py").read_text(), f"mavguard.{name}"), name


def test_replay_without_its_model_says_which_file(capsys):
    assert main(["replay", "x.tlog", "--model", "m.mgm"]) == 2
    assert "m.mgm" in capsys.readouterr().err


@pytest.mark.realtime
@pytest.mark.slow
def test_bench_json_carries_the_contract_keys(quadrotor_model_file):
    rc, out, err = _run(["bench", "--model", str(quadrotor_model_file), "--json", "--requests", "200"], timeout=240)
    assert rc == 0, err
    doc = json.loads(out)
    assert set(doc["decision_us"]) >= {"p50", "p99", "max"} and set(doc["detector_us"]) >= {"p50", "p99", "max"}
    assert set(doc["end_to_end_added_us"]) >= {"p50", "p99"} and set(doc["passthrough_us"]) >= {"p50", "p99"}
    assert doc["candidates_D"] == 64
    assert doc["decision_us"]["p50"] <= doc["decision_us"]["p99"] <= doc["decision_us"]["max"]
    assert doc["decision_cpu_us"]["n"] == doc["decision_us"]["n"] and doc["decision_cpu_us"]["p50"] > 0
    assert doc["mavguard_us"]["n"] > 100 and doc["passthrough_us"]["n"] > 100
