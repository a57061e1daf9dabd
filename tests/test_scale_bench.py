"""`training.scale_bench` run tiny: its output is complete and consistent (no timing is asserted:
the numbers are the command's to print, not a test's to judge)."""

from __future__ import annotations

import json
import statistics

import numpy as np
import pytest

from training import scale_bench
from training.problem_spec import load_problem


def test_the_simulator_sleeps_and_returns_the_bars_compliance(tmp_path):
    sim = load_problem(scale_bench.write_problem(tmp_path / "sim", 0.0)).simulator
    y, cost = sim.run_one(np.array([2.0, 4.0]), 0.05)
    assert y.tolist() == [0.5 / 2.0 + 0.5 / 4.0] and cost == 1.0


def test_an_executor_column_that_is_none_is_refused():
    assert scale_bench.parse_spec("inline") == ("inline", 1)
    assert scale_bench.parse_spec("local:8") == ("local", 8)
    assert scale_bench.parse_spec("dask:4") == ("dask", 4)
    for bad in ("local", "local:0", "dask:x", "ray:2"):
        with pytest.raises(SystemExit, match="is not inline, local:N or dask:N"):
            scale_bench.parse_spec(bad)


@pytest.mark.slow
def test_a_tiny_bench_reports_every_cell_and_ratios_that_follow_from_its_times(capsys):
    argv = ["--runs", "8", "--sleep-s", "0.05", "--samplers", "random", "--executors", "inline,local:2",
            "--repeats", "2", "--json"]
    assert scale_bench.main(argv) == 0
    out, err = capsys.readouterr()
    doc = json.loads(out)
    assert (doc["runs"], doc["sleep_s"], doc["repeats"]) == (8, 0.05, 2)
    cells = doc["cells"]
    assert sorted((c["sampler"], c["executor"], c["repeat"]) for c in cells) == [
        ("random", "inline", 0), ("random", "inline", 1), ("random", "local:2", 0), ("random", "local:2", 1)]
    for c in cells:
        assert c["runs"] == 8 and c["failed_runs"] == 0
        assert c["batch"] == c["width"] == (1 if c["executor"] == "inline" else 2)
        assert c["wall_s"] > 0 and c["driver_cpu_s"] >= 0 and c["driver_busy"] == c["driver_cpu_s"] / c["wall_s"]
        inline = next(d for d in cells if d["executor"] == "inline" and d["repeat"] == c["repeat"])
        assert c["ratio_to_inline"] == c["wall_s"] / inline["wall_s"]
    assert [(r["sampler"], r["executor"]) for r in doc["summary"]] == [("random", "inline"), ("random", "local:2")]
    for r in doc["summary"]:
        mine = [c for c in cells if c["executor"] == r["executor"]]
        for key in ("wall_s", "driver_cpu_s", "driver_busy", "ratio_to_inline"):
            xs = [c[key] for c in mine]
            assert r[key] == {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "n": 2}
    assert len([line for line in err.splitlines() if line.startswith("repeat ")]) == 4
    table = scale_bench.format_table(doc).splitlines()
    assert len(table) == 2 + 2 and table[1].split()[-2:] == ["driver", "busy"]
    assert table[2].split()[:2] == ["random", "inline"] and table[3].split()[:2] == ["random", "local:2"]
