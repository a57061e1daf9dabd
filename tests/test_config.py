"""The typed config loader: unknown keys, ranges, types, dotted nested keys, YAML errors, shipped files."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from mavguard.config import DaemonConfig, DetectorConfig, FilterConfig, from_mapping, load, load_yaml, option, to_mapping
from mavguard.errors import ConfigError, MavguardError

REPO = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO / "config"


@dataclass(frozen=True)
class Inner:
    rate_hz: float = option(10.0, lo=0.1, hi=100.0, doc="how often")
    names: list[str] = option(factory=list, doc="some names")


@dataclass(frozen=True)
class Outer:
    required: int = option(doc="no default: must be given")
    mode: str = option("a", choices=("a", "b"), doc="a or b")
    enabled: bool = option(True, doc="on or off")
    gains: list[float] = option(factory=lambda: [1.0], lo=0.0, hi=5.0, doc="each in 0..5")
    maybe: float | None = option(None, lo=0.0, doc="optional")
    inner: Inner = option(factory=Inner)


def test_valid_mapping_builds_typed_tree():
    cfg = from_mapping(Outer, {"required": 3, "mode": "b", "gains": [0, 2.5], "maybe": 1,
                               "inner": {"rate_hz": 50, "names": ["x"]}})
    assert cfg == Outer(required=3, mode="b", gains=[0.0, 2.5], maybe=1.0, inner=Inner(50.0, ["x"]))
    assert isinstance(cfg.inner.rate_hz, float) and isinstance(cfg.maybe, float)
    assert from_mapping(Outer, {"required": 1, "maybe": None}).maybe is None


def test_unknown_key_names_it_and_lists_the_allowed():
    with pytest.raises(ConfigError, match=r"^modee: unknown key \(allowed: enabled, gains, inner, maybe, mode, required\)$") as info:
        from_mapping(Outer, {"required": 1, "modee": "a"})
    assert info.value.key == "modee"
    assert info.value.allowed == "enabled, gains, inner, maybe, mode, required"


def test_unknown_nested_key_is_dotted():
    with pytest.raises(ConfigError, match=r"^inner\.rate: unknown key \(allowed: names, rate_hz\)$"):
        from_mapping(Outer, {"required": 1, "inner": {"rate": 5}})


@pytest.mark.parametrize("data, key, allowed", [
    ({"inner": {"rate_hz": 1000}}, "inner.rate_hz", "0.1 .. 100.0"),
    ({"inner": {"rate_hz": 0.0}}, "inner.rate_hz", "0.1 .. 100.0"),
    ({"gains": [1.0, 6.0]}, "gains", "0.0 .. 5.0"),
    ({"maybe": -1.0}, "maybe", "0.0 .. inf"),
    ({"mode": "c"}, "mode", "a, b"),
])
def test_out_of_range_names_key_and_range(data, key, allowed):
    with pytest.raises(ConfigError) as info:
        from_mapping(Outer, {"required": 1, **data})
    assert info.value.key == key
    assert info.value.allowed == allowed
    assert str(info.value).startswith(f"{key}: ")
    assert f"(allowed: {allowed})" in str(info.value)


@pytest.mark.parametrize("data, key, match", [
    ({"required": "3"}, "required", r"'3' is not an integer"),
    ({"required": 2.5}, "required", r"2\.5 is not an integer"),
    ({"required": True}, "required", r"True is not an integer"),
    ({"enabled": "yes"}, "enabled", r"'yes' is not a boolean.*allowed: true, false"),
    ({"inner": {"rate_hz": "fast"}}, "inner.rate_hz", r"'fast' is not a number"),
    ({"inner": {"rate_hz": False}}, "inner.rate_hz", r"False is not a number"),
    ({"gains": 1.0}, "gains", r"1\.0 is not a list"),
    ({"inner": {"names": ["x", 3]}}, "inner.names[1]", r"3 is not a string"),
    ({"inner": [1, 2]}, "inner", r"expected a mapping, got list"),
])
def test_wrong_type_names_the_key(data, key, match):
    with pytest.raises(ConfigError, match=match) as info:
        from_mapping(Outer, {"required": 1, **data})
    assert info.value.key == key


def test_missing_required_key_names_it_and_its_doc():
    with pytest.raises(ConfigError, match=r"^required: missing \(allowed: no default: must be given\)$"):
        from_mapping(Outer, {})


def test_nan_is_out_of_every_range():
    # NaN compares false with everything: a range check written as `v < lo or v > hi` lets it through
    with pytest.raises(ConfigError, match=r"filter\.sigma_alpha.*out of range.*0\.0 \.\. 10\.0"):
        from_mapping(DaemonConfig, {"filter": {"sigma_alpha": float("nan")}})


def test_daemon_defaults_round_trip():
    cfg = DaemonConfig()
    assert from_mapping(DaemonConfig, to_mapping(cfg)) == cfg
    assert from_mapping(DaemonConfig, None) == cfg
    assert from_mapping(DaemonConfig, {"filter": {"candidates": 8}}).filter == FilterConfig(candidates=8)


@pytest.mark.parametrize("data, key, allowed", [
    ({"filter": {"candidates": 0}}, "filter.candidates", "1 .. 4096"),
    ({"filter": {"candidates": 5000}}, "filter.candidates", "1 .. 4096"),
    ({"filter": {"mode": "fast"}}, "filter.mode", "minimax, paper"),
    ({"detector": {"debounce": 0}}, "detector.debounce", "1 .. 1000"),
    ({"filter": {"candidatez": 3}}, "filter.candidatez", None),
])
def test_daemon_config_keys_are_dotted(data, key, allowed):
    with pytest.raises(ConfigError) as info:
        from_mapping(DaemonConfig, data)
    assert info.value.key == key
    if allowed is not None:
        assert info.value.allowed == allowed
    else:
        assert "candidates" in info.value.allowed and "sigma_alpha" in info.value.allowed


def test_load_names_the_file_and_dotted_key(tmp_path):
    path = tmp_path / "daemon.yaml"
    path.write_text("filter:\n  candidates: 64\n  sigma_alpha: 20.0\n")
    with pytest.raises(ConfigError, match=r"daemon\.yaml: filter\.sigma_alpha: 20\.0 is out of range \(allowed: 0\.0 \.\. 10\.0\)") as info:
        load(DaemonConfig, path)
    assert info.value.source == str(path)
    assert info.value.key == "filter.sigma_alpha"


def test_load_valid_file(tmp_path):
    path = tmp_path / "daemon.yaml"
    path.write_text("# comment only sections are fine\nfilter:\n  candidates: 16\n  fallback: drop\ndetector:\n  k_sigma: 4\n")
    cfg = load(DaemonConfig, path)
    assert cfg.filter.candidates == 16 and cfg.filter.fallback == "drop"
    assert cfg.detector == DetectorConfig(k_sigma=4.0)


def test_empty_file_gives_defaults(tmp_path):
    path = tmp_path / "empty.yaml"
    path.write_text("# nothing\n")
    assert load(DaemonConfig, path) == DaemonConfig()


def test_yaml_syntax_error_names_file_and_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("filter:\n  candidates: 64\n  mode: [minimax\ndetector:\n  debounce: 3\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml: is not valid YAML at line \d+") as info:
        load_yaml(path)
    line = int(str(info.value).split("at line ")[1].split(":")[0])
    assert 3 <= line <= 5
    with pytest.raises(ConfigError, match="is not valid YAML at line"):
        load(DaemonConfig, path)


def test_yaml_tab_indent_error_names_line(tmp_path):
    path = tmp_path / "tabs.yaml"
    path.write_text("filter:\n  candidates: 64\n\tmode: paper\n")
    with pytest.raises(ConfigError, match=r"at line 3"):
        load_yaml(path)


def test_top_level_must_be_a_mapping(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"list\.yaml: \(top level\): expected a mapping, got list"):
        load(DaemonConfig, path)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.yaml: cannot read"):
        load(DaemonConfig, tmp_path / "nope.yaml")


def test_config_error_is_a_mavguard_value_error():
    err = ConfigError("a.b", "is wrong", "1 .. 2", source="x.yaml")
    assert isinstance(err, MavguardError) and isinstance(err, ValueError)
    assert str(err) == "x.yaml: a.b: is wrong (allowed: 1 .. 2)"
    assert (err.key, err.problem, err.allowed, err.source) == ("a.b", "is wrong", "1 .. 2", "x.yaml")


def test_shipped_daemon_yaml_loads():
    path = CONFIG_DIR / "daemon.yaml"
    if not path.exists():
        pytest.skip("config/daemon.yaml is not shipped yet")
    assert isinstance(load(DaemonConfig, path), DaemonConfig)


def _shipped_problem_files():
    return sorted((CONFIG_DIR / "problems").glob("*.y*ml"))


@pytest.mark.parametrize("path", _shipped_problem_files(), ids=lambda p: p.name)
def test_shipped_problem_yaml_loads(path):
    from training.problem_spec import load_problem

    problem = load_problem(path)
    assert problem.dim >= 1 and problem.envelope.limits


def test_every_shipped_yaml_parses():
    files = sorted(CONFIG_DIR.rglob("*.yaml")) + sorted(CONFIG_DIR.rglob("*.yml"))
    assert files, "config/ ships no YAML at all"
    for path in files:
        assert isinstance(load_yaml(path), dict), path


@pytest.mark.parametrize("section, old, new", [("detector", "min_cutoff", "min_cutoff_reward"),
                                               ("detector", "sensor_min_rad_s", "sensor_min_cutoff_rad_s"),
                                               ("estimator", "accel_noise_rad_s2", "accel_psd_rad2_s3")])
def test_a_renamed_key_still_loads_under_its_former_name(section, old, new):
    cfg = from_mapping(DaemonConfig, {section: {old: 0.5}})
    assert getattr(getattr(cfg, section), new) == 0.5
    with pytest.raises(ConfigError, match=rf"^{section}\.{old}: is the former name of {new}"):
        from_mapping(DaemonConfig, {section: {old: 0.5, new: 0.5}})


def test_settings_built_in_code_are_checked_as_a_file_is():
    with pytest.raises(ConfigError, match=r"^debounce: 0 is out of range \(allowed: 1 \.\. 1000\)$"):
        DetectorConfig(debounce=0)
    with pytest.raises(ConfigError, match=r"^mode: 'fast' is not one of the choices"):
        FilterConfig(mode="fast")


def test_monitor_settings_take_the_sections_they_need():
    from mavguard.monitor import MonitorSettings

    cfg = from_mapping(DaemonConfig, {"filter": {"candidates": 8}, "identity": {"vehicle_types": [2]},
                                      "links": {"vehicle_timeout_s": 1.5}, "rc": {"expo": 0.2}})
    s = MonitorSettings.of(cfg)
    assert (s.filter, s.detector, s.estimator, s.rc, s.alarms) == (cfg.filter, cfg.detector, cfg.estimator, cfg.rc, cfg.alarms)
    assert (s.vehicle_types, s.vehicle_timeout_s) == ((2,), 1.5)
    assert MonitorSettings.of(DaemonConfig()) == MonitorSettings()
