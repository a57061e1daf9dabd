"""Scenario files: defaults, validation errors that name the key, the example scenarios."""

from pathlib import Path

import pytest

from sitl_mock.errors import ScenarioError
from sitl_mock.scenario import FAULT_KINDS, Scenario, load_scenario, scenario_from_dict

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"


def test_an_empty_scenario_is_all_defaults():
    assert scenario_from_dict({}) == Scenario()
    assert scenario_from_dict(None) == Scenario()


def test_a_number_broadcasts_to_all_three_axes():
    s = scenario_from_dict({"vehicle": {"rate_time_constant_s": 0.2}})
    assert s.vehicle.rate_time_constant_s == (0.2, 0.2, 0.2)


@pytest.mark.parametrize("data, match", [
    ({"vehicel": {}}, r"vehicel: unknown key; allowed: name, seed"),
    ({"vehicle": {"sysid": 300}}, r"vehicle\.sysid: must be an integer in \[1, 255\], got 300"),
    ({"vehicle": {"sysid": 1.5}}, r"vehicle\.sysid: must be an integer"),
    ({"vehicle": {"autopilot": "inav"}}, r"vehicle\.autopilot: must be one of px4, ardupilot"),
    ({"vehicle": {"autopilot": "ardupilot", "initial_mode": "OFFBOARD"}},
     r"vehicle\.initial_mode: must be one of STABILIZE, ACRO, GUIDED, got 'OFFBOARD'"),
    ({"vehicle": {"rate_time_constant_s": [0.1, 0.1]}},
     r"vehicle\.rate_time_constant_s: must be a number or a list of 3 numbers"),
    ({"vehicle": {"rate_time_constant_s": [0.1, 0.0, 0.1]}},
     r"vehicle\.rate_time_constant_s\.1: must be a number in \[0\.001, 5\]"),
    ({"telemetry": {"attitude_rate_hz": 400}},
     r"telemetry\.attitude_rate_hz: must be a number in \[50, 250\], got 400"),
    ({"telemetry": {"attitude_rate_hz": "fast"}}, r"telemetry\.attitude_rate_hz: must be a number"),
    ({"faults": [{"kind": "smoke", "start_s": 1}]},
     r"faults\[0\]\.kind: must be one of noise, bias, drift, stuck, dropout, spoof"),
    ({"faults": [{"kind": "noise", "start_s": 1}]}, r"faults\[0\]\.factor: must be a number"),
    ({"faults": [{"kind": "noise", "factor": 2, "start_s": 5, "end_s": 4}]},
     r"faults\[0\]\.end_s: must be after start_s \(5\)"),
    ({"faults": [{"kind": "bias", "start_s": 1, "value": 0.1, "factor": 2}]},
     r"faults\[0\]\.factor: unknown key; allowed: kind, start_s, end_s, sensor, axes, value"),
    ({"faults": [{"kind": "bias", "start_s": 1, "value": 0.1, "axes": ["x"]}]},
     r"faults\[0\]\.axes: must be a non-empty list of distinct names from roll, pitch, yaw"),
    ({"sensors": {"gyro_noise_rad_s": 0}, "faults": [{"kind": "noise", "factor": 3, "start_s": 1}]},
     r"faults\[0\]\.factor: multiplies the nominal gyro noise, which is 0"),
    ({"faults": [{"kind": "spoof", "start_s": 1, "sysid": 1, "compid": 1}]},
     r"faults\[0\]\.sysid: a spoofer needs a sysid/compid other than the vehicle's"),
    ({"faults": [{"kind": "spoof", "start_s": 1, "sysid": 9, "values": {"roll": 1}}]},
     r"faults\[0\]\.values\.roll: unknown key; allowed: roll_rad"),
    ({"pilot": {"keyframes": [{"t_s": 2}, {"t_s": 1}]}},
     r"pilot\.keyframes\[1\]\.t_s: keyframes must be in increasing time"),
    ({"pilot": {"keyframes": [{"t_s": 0, "throttle": 1.5}]}},
     r"pilot\.keyframes\[0\]\.throttle: must be a number in \[0, 1\]"),
    ({"offboard": {"segments": [{"start_s": 1, "end_s": 2, "type_mask": 256}]}},
     r"offboard\.segments\[0\]\.type_mask: must be an integer in \[0, 255\]"),
    ({"offboard": {"mode": "GUIDED"}}, r"offboard\.mode: must be one of STABILIZED, ACRO, OFFBOARD"),
    ({"faults": {"kind": "noise"}}, r"faults: must be a list, got dict"),
])
def test_invalid_keys_are_named_with_what_is_allowed(data, match):
    with pytest.raises(ScenarioError, match=match) as info:
        scenario_from_dict(data)
    assert info.value.key in str(info.value)


def test_bad_yaml_and_missing_file_name_the_place(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("vehicle:\n  sysid: [1\n")
    with pytest.raises(ScenarioError, match=r"bad\.yaml: line \d+, column \d+: not valid YAML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match=r"missing\.yaml: <file>: cannot read"):
        load_scenario(tmp_path / "missing.yaml")


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.yaml")), ids=lambda p: p.name)
def test_example_scenarios_load(path):
    scenario = load_scenario(path)
    assert scenario.name == path.stem
    # every key is commented: each non-blank line that sets something carries a comment,
    # or belongs to a commented block (list items under a commented key)
    for line in path.read_text().splitlines():
        stripped = line.strip()
        if stripped and not stripped.startswith("#") and not stripped.startswith("- {"):
            assert "#" in line, f"{path.name}: uncommented line {line!r}"


def test_the_all_faults_example_has_every_fault_kind():
    kinds = {f.kind for f in load_scenario(SCENARIOS / "all_faults.yaml").faults}
    assert kinds == set(FAULT_KINDS)
    gyro = load_scenario(SCENARIOS / "gyro_fault.yaml").faults
    assert [(f.kind, f.sensor, f.start_s) for f in gyro] == [("noise", "gyro", 10.0)]
