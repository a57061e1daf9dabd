"""``mavguard`` on the command line: start-up errors are one line and a non-zero exit; bench JSON."""

from __future__ import annotations

import json

import pytest
from daemon_peers import start

from conftest import free_udp_port
from mavguard.cli import main

pytestmark = pytest.mark.integration


def _run(args, timeout=60):
    proc = start(["-m", "mavguard.cli", *args])
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


@pytest.mark.parametrize("args, code, pattern", [
    (["--master", "bogus:thing", "--out", "udpin:127.0.0.1:{port}"], 2, "unknown scheme 'bogus'"),
    (["--master", "udpout:127.0.0.1:notaport", "--out", "udpin:127.0.0.1:{port}"], 2, "is not a number"),
    (["--master", "/dev/ttyNOPE0,57600", "--out", "udpin:127.0.0.1:{port}"], 1, "cannot open master link"),
])
def test_bad_connection_is_one_line_and_non_zero(quadrotor_model_file, args, code, pattern):
    args = [a.format(port=free_udp_port()) for a in args]
    rc, _, err = _run(["run", *args, "--model", str(quadrotor_model_file), "--quiet"])
    assert rc == code
    lines = err.strip().splitlines()
    assert len(lines) == 1 and pattern in lines[0] and lines[0].startswith("mavguard run: ")


def test_bad_model_and_bad_config_are_one_line_and_exit_2(tmp_path, quadrotor_model_file):
    junk = tmp_path / "junk.mgm"
    junk.write_bytes(b"not a model")
    port = free_udp_port()
    rc, _, err = _run(["run", "--master", "udpout:127.0.0.1:9", "--out", f"udpin:127.0.0.1:{port}", "--model", str(junk)])
    assert rc == 2 and "not a mavguard model file" in err and len(err.strip().splitlines()) == 1
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text("filter:\n  candidates: 0\n")
    rc, _, err = _run(["run", "--master", "udpout:127.0.0.1:9", "--out", f"udpin:127.0.0.1:{port}",
                       "--model", str(quadrotor_model_file), "--config", str(cfg)])
    assert rc == 2 and "filter.candidates" in err and "1 .. 4096" in err and len(err.strip().splitlines()) == 1


def test_replay_is_not_there_yet(capsys):
    assert main(["replay", "x.tlog", "--model", "m.mgm"]) == 2
    assert "not yet implemented" in capsys.readouterr().err


@pytest.mark.slow
def test_bench_json_carries_the_contract_keys(quadrotor_model_file):
    rc, out, err = _run(["bench", "--model", str(quadrotor_model_file), "--json", "--requests", "200"], timeout=240)
    assert rc == 0, err
    doc = json.loads(out)
    assert set(doc["decision_us"]) >= {"p50", "p99", "max"} and set(doc["detector_us"]) >= {"p50", "p99", "max"}
    assert set(doc["end_to_end_added_us"]) >= {"p50", "p99"} and set(doc["passthrough_us"]) >= {"p50", "p99"}
    assert doc["candidates_D"] == 64
    assert doc["decision_us"]["p50"] <= doc["decision_us"]["p99"] <= doc["decision_us"]["max"]
    assert doc["mavguard_us"]["n"] > 100 and doc["passthrough_us"]["n"] > 100
