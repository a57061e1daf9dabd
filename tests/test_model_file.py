"""The model file (mavguard/model.py, mavguard/model_file.py): a trained envelope survives save ->
load bit for bit, any other file (a changed byte, truncated, padded, another version, not a model)
is refused with ModelFileError and executes nothing, a version-1 file says how to convert it and
converts to the same arrays, and the daemon's path works with torch and scikit-learn unimportable."""

from __future__ import annotations

import ast
import hashlib
import io
import json
import os
import pickle
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mavguard.envelope import Limit
from mavguard.errors import ModelFileError
from mavguard.model import EnvelopeModel, SVMParams, load_model, model_from_bytes, save_model
from mavguard.model_file import FORMAT_VERSION, encode
from training.cli import main as train_main
from training.convert import convert
from training.problems import get_problem
from training.samplers import make_sampler
from training.trainer import TrainConfig, fit

from test_imports import imported_modules

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A seeded bar2 sac fit, its sampler (with the torch critic) and the file it was saved to."""
    problem = get_problem("bar2")
    sampler = make_sampler("sac")
    res = fit(problem, sampler, TrainConfig(budget_runs=40, pool_size=5000, check_size=500, shipped_critic="reward"), seed=0)
    path = tmp_path_factory.mktemp("model") / "bar2.mgm"
    save_model(res.model, path)
    return problem, res, sampler, path


@pytest.fixture(scope="module")
def trained_qoi(tmp_path_factory):
    """A seeded quadrotor fit that ships the default critic (QoIs, then the known limits)."""
    problem = get_problem("quadrotor")
    res = fit(problem, make_sampler("random"), TrainConfig(budget_runs=60, pool_size=5000, check_size=500), seed=0)
    path = tmp_path_factory.mktemp("model") / "quadrotor.mgm"
    save_model(res.model, path)
    return problem, res, path


@pytest.fixture(scope="module")
def model_bytes(trained) -> bytes:
    return trained[3].read_bytes()


def split(data: bytes) -> tuple[dict, bytes]:
    """The safetensors header (parsed) and the tensor data of a file."""
    (n,) = struct.unpack_from("<Q", data)
    return json.loads(data[8:8 + n]), data[8 + n:]


def frame(header_text: bytes, body: bytes) -> bytes:
    return struct.pack("<Q", len(header_text)) + header_text + body


def resealed(data: bytes, *, description=None, arrays=None, metadata=None) -> bytes:
    """The file with its model description, arrays or metadata entries replaced, written as
    save_model writes and with a valid checksum over the result."""
    model = model_from_bytes(data)
    d, a = model.to_parts()
    out = encode(d if description is None else description, a if arrays is None else arrays)
    if metadata:
        header, body = split(out)
        header["__metadata__"].update(metadata)
        meta = {k: v for k, v in header["__metadata__"].items() if k != "sha256"}
        canon = lambda h: json.dumps(h, sort_keys=True, separators=(",", ":")).encode()  # noqa: E731
        header["__metadata__"]["sha256"] = hashlib.sha256(canon({**header, "__metadata__": meta}) + body).hexdigest()
        text = canon(header)
        out = frame(text + b" " * (-len(text) % 8), body)
    return out


def write(tmp_path, data: bytes, name="m.mgm"):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def write_v1(model: EnvelopeModel, path, header: dict | None = None) -> Path:
    """``model`` in format version 1 (magic, u16 version, JSON header, torch.save payload, SHA-256),
    as mavguard wrote it before version 2."""
    description, arrays = model.to_parts()
    text = json.dumps(description if header is None else header, sort_keys=True).encode()
    buf = io.BytesIO()
    torch.save({k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float64)) for k, v in arrays.items()}, buf)
    body = b"MVGMODEL" + struct.pack("<HI", 1, len(text)) + text + struct.pack("<Q", len(buf.getvalue())) + buf.getvalue()
    path = Path(path)
    path.write_bytes(body + hashlib.sha256(body).digest())
    return path


def same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype == np.float64 and a.shape == b.shape and a.tobytes() == b.tobytes()


# --- round trip ---------------------------------------------------------------------------------


def test_decision_function_survives_save_and_load(trained):
    problem, res, _, path = trained
    loaded = load_model(path)
    test = problem.test_set
    expected = res.classifier.decision_function(problem.box.to_unit(test))
    np.testing.assert_allclose(loaded.decision_function(test), expected, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(loaded.decision_function(test), res.model.decision_function(test))
    assert same_bits(loaded.svm.support_vectors, res.classifier.support_vectors_)
    assert same_bits(loaded.svm.dual_coef, res.classifier.dual_coef_[0])
    # the gamma the classifier was fitted with shows in the decisions above; here, that the file keeps it
    assert loaded.svm.intercept == res.classifier.intercept_[0] and loaded.svm.gamma == res.model.svm.gamma


def test_critic_survives_save_and_load(trained):
    problem, res, sampler, path = trained
    loaded = load_model(path)
    test = problem.test_set
    np.testing.assert_array_equal(loaded.critic_reward(test), res.model.critic_reward(test))
    torch_rbar = sampler.sac.predict_reward(problem.box.to_unit(test))
    np.testing.assert_allclose(loaded.critic_reward(test), torch_rbar, rtol=0, atol=1e-9)
    for twin, twin_back in zip(res.model.critic.critics, loaded.critic.critics):
        for (w, b), (w2, b2) in zip(twin, twin_back):
            assert same_bits(w, w2) and same_bits(b, b2)


def test_a_qoi_critic_survives_save_and_load_and_applies_the_limits(trained_qoi):
    problem, res, path = trained_qoi
    loaded = load_model(path)
    assert loaded.critic.output == res.model.critic.output == "qoi"
    assert same_bits(loaded.critic.out_mean, res.model.critic.out_mean)
    test = problem.test_set[:2000]
    np.testing.assert_array_equal(loaded.critic_reward(test), res.model.critic_reward(test))
    q = loaded.critic.qois(problem.box.to_unit(test))
    assert q.shape == (len(test), 3)
    np.testing.assert_allclose(loaded.critic_reward(test), -np.abs(problem.envelope.f_hat(q)), rtol=0, atol=1e-12)
    # 60 uniform noisy runs already put the estimated QoIs near the truth (the phi_dot QoI is an input)
    assert np.median(np.abs(q[:, 1] - problem.truth(test)[:, 1])) < 0.3


def test_arrays_round_trip_bit_for_bit_whatever_their_bits(trained, tmp_path):
    # every float64 bit pattern: signed zeros, subnormals, infinities, NaNs with payloads
    m = trained[1].model
    rng = np.random.default_rng(11)
    bits = rng.integers(0, 2**63, size=(40, 2), dtype=np.uint64) | (rng.integers(0, 2, (40, 2), dtype=np.uint64) << 63)
    special = np.array([0.0, -0.0, 5e-324, -2.2e-308, np.inf, -np.inf, np.nan, 1.0], float)
    bits[:4] = special.view(np.uint64).reshape(4, 2)
    bits[5, 0] = 0x7FF0_0000_0000_0001  # a signalling NaN
    sv = bits.view(np.float64)
    svm = SVMParams(sv, sv[:, 0].copy(), m.svm.intercept, m.svm.gamma)
    loaded = load_model(save_model(EnvelopeModel(m.box, m.envelope, svm, m.critic, m.error_stats, m.meta), tmp_path / "b.mgm"))
    assert same_bits(loaded.svm.support_vectors, sv) and same_bits(loaded.svm.dual_coef, sv[:, 0])


def test_meta_error_stats_box_and_envelope_survive_save_and_load(trained):
    problem, res, _, path = trained
    loaded = load_model(path)
    assert loaded.meta.pop("path") == str(path)
    assert loaded.meta == res.model.meta
    assert loaded.error_stats == res.model.error_stats
    assert loaded.error_stats["n"] == 40 and "before_run" in loaded.error_stats
    assert loaded.box == problem.box
    assert loaded.envelope.as_dict() == problem.envelope.as_dict()


def test_a_model_without_critic_round_trips_and_says_it_has_none(trained, tmp_path):
    _, res, _, _ = trained
    m = res.model
    path = save_model(EnvelopeModel(m.box, m.envelope, m.svm, None, {}, {"sampler": "x"}), tmp_path / "nc.mgm")
    loaded = load_model(path)
    assert loaded.critic is None
    with pytest.raises(ModelFileError, match="no critic"):
        loaded.critic_reward(np.array([[5.0, 5.0]]))
    assert not list(tmp_path.glob("*.part"))


def test_saving_is_deterministic_and_a_loaded_model_saves_to_the_same_bytes(trained, tmp_path):
    _, res, _, path = trained
    assert save_model(res.model, tmp_path / "again.mgm").read_bytes() == path.read_bytes()
    # where it was loaded from is not part of the file
    assert save_model(load_model(path), tmp_path / "resaved.mgm").read_bytes() == path.read_bytes()


def test_the_file_is_a_safetensors_file_that_the_safetensors_package_reads(trained):
    from safetensors import safe_open
    from safetensors.numpy import load_file

    _, res, _, path = trained
    arrays = load_file(str(path))
    description, want = res.model.to_parts()
    assert arrays.keys() == want.keys() and all(same_bits(arrays[k], want[k]) for k in want)
    with safe_open(str(path), "np") as f:
        meta = f.metadata()
    assert FORMAT_VERSION == 2 and (meta["format"], meta["format_version"]) == ("mavguard-model", "2")
    assert json.loads(meta["model"]) == json.loads(json.dumps(description)) and len(meta["sha256"]) == 64


# --- refused: a changed byte, truncated, padded, another version, not a model ------------------


def test_every_changed_byte_of_the_header_and_framing_is_refused(model_bytes):
    (n,) = struct.unpack_from("<Q", model_bytes)
    for pos in range(8 + n):
        for flip in (0x01, 0x20, 0x80):
            data = bytearray(model_bytes)
            data[pos] ^= flip
            with pytest.raises(ModelFileError):
                model_from_bytes(bytes(data))


def test_a_changed_byte_in_the_arrays_is_refused_as_a_checksum_mismatch(model_bytes):
    (n,) = struct.unpack_from("<Q", model_bytes)
    rng = np.random.default_rng(3)
    positions = sorted({8 + n, len(model_bytes) - 1, *rng.integers(8 + n, len(model_bytes), 200).tolist()})
    for pos in positions:
        for flip in (0x01, 0xFF):
            data = bytearray(model_bytes)
            data[pos] ^= flip
            with pytest.raises(ModelFileError, match="checksum mismatch"):
                model_from_bytes(bytes(data))


def test_a_header_that_means_the_same_but_is_not_as_written_is_refused(model_bytes):
    header, body = split(model_bytes)
    (n,) = struct.unpack_from("<Q", model_bytes)
    compact = json.dumps(header, separators=(",", ":")).encode()
    texts = [json.dumps(header, sort_keys=True).encode(), json.dumps(header, sort_keys=True, separators=(",", ":")).encode() + b"\t",
             compact, compact + b" " * 8]  # the writer pads with fewer than 8 spaces
    # the compact text is the one written when its length needs no padding (one header in eight)
    altered = [t for t in texts if t != model_bytes[8:8 + n]]
    assert len(altered) >= 3
    for text in altered:
        with pytest.raises(ModelFileError, match="altered"):
            model_from_bytes(frame(text, body))


@pytest.mark.parametrize("keep", ["inside the length", "inside the header", "inside the arrays", "all but the last byte"])
def test_a_truncated_file_is_refused(model_bytes, tmp_path, keep):
    (n,) = struct.unpack_from("<Q", model_bytes)
    cut = {"inside the length": 5, "inside the header": 8 + n // 2, "inside the arrays": 8 + n + 100,
           "all but the last byte": len(model_bytes) - 1}[keep]
    with pytest.raises(ModelFileError, match="truncated"):
        load_model(write(tmp_path, model_bytes[:cut]))


def test_a_padded_file_is_refused(model_bytes, tmp_path):
    with pytest.raises(ModelFileError, match="padded"):
        load_model(write(tmp_path, model_bytes + b"\0"))


@pytest.mark.parametrize("version", ["0", "1", "3", "65535", ""])
def test_another_format_version_is_refused(model_bytes, version):
    data = resealed(model_bytes, metadata={"format_version": version})  # checksum valid: only the version is wrong
    with pytest.raises(ModelFileError, match=f"format version {version};"):
        model_from_bytes(data)


def test_the_reseal_helper_reproduces_the_file(model_bytes):
    assert resealed(model_bytes) == model_bytes
    assert resealed(model_bytes, metadata={"format_version": "2"}) == model_bytes  # so the refusals above are about the one change


def test_a_version_1_file_is_refused_with_the_command_that_converts_it(trained, tmp_path):
    old = write_v1(trained[1].model, tmp_path / "old.mgm")
    with pytest.raises(ModelFileError, match=r"format version 1 .*mavguard-train convert OLD NEW") as info:
        load_model(old)
    assert "mavguard[train]" in str(info.value) and str(old) in str(info.value)


@pytest.mark.parametrize("kind", ["empty", "text", "torch checkpoint", "pickle", "json", "plain safetensors",
                                  "directory", "missing"])
def test_a_non_model_file_is_refused(tmp_path, kind):
    path = tmp_path / "thing"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("hello, I am not a model\n")
    elif kind == "torch checkpoint":
        torch.save({"svm.support_vectors": torch.zeros(2, 2)}, path)
    elif kind == "pickle":
        path.write_bytes(pickle.dumps({"svm.support_vectors": np.zeros((2, 2))}))
    elif kind == "json":
        path.write_text('{"svm": {"intercept": 0.0, "gamma": 1.0}}')
    elif kind == "plain safetensors":
        from safetensors.numpy import save_file

        save_file({"svm.support_vectors": np.zeros((2, 2))}, str(path), metadata={"format": "other"})
    elif kind == "directory":
        path.mkdir()
    with pytest.raises(ModelFileError, match="not a mavguard model file|cannot read"):
        load_model(path)


@pytest.mark.parametrize("description", [{}, {"svm": {}}, {"box": 3}])
def test_a_sealed_description_that_is_not_a_model_is_refused(model_bytes, description):
    with pytest.raises(ModelFileError, match="inconsistent"):
        model_from_bytes(resealed(model_bytes, description=description))


@pytest.mark.parametrize("change", ["an array missing", "a critic layer of another width", "float32 in the table",
                                    "a hole between arrays"])
def test_a_sealed_tensor_table_that_does_not_fit_the_model_is_refused(model_bytes, change):
    model = model_from_bytes(model_bytes)
    description, arrays = model.to_parts()
    if change == "an array missing":
        del arrays["svm.dual_coef"]
        data = encode(description, arrays)
    elif change == "a critic layer of another width":
        arrays["critic.0.1.weight"] = arrays["critic.0.1.weight"][:, :-1]
        data = encode(description, arrays)
    else:
        header, body = split(model_bytes)
        name = sorted(k for k in header if k != "__metadata__")[0]
        if change == "float32 in the table":
            header[name]["dtype"] = "F32"
        else:
            header[name]["data_offsets"][0] += 8
        meta = {k: v for k, v in header["__metadata__"].items() if k != "sha256"}
        canon = lambda h: json.dumps(h, sort_keys=True, separators=(",", ":")).encode()  # noqa: E731
        header["__metadata__"]["sha256"] = hashlib.sha256(canon({**header, "__metadata__": meta}) + body).hexdigest()
        text = canon(header)
        data = frame(text + b" " * (-len(text) % 8), body)
    with pytest.raises(ModelFileError, match="inconsistent|altered"):
        model_from_bytes(data)


# --- loading executes nothing from the file ---------------------------------------------------


class _MakesMarker:
    """Unpickling this calls ``os.mkdir(marker)``: what a hostile model file would do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


@pytest.mark.parametrize("where", ["as the whole file", "as the tensor data", "as the model description"])
def test_a_pickle_that_would_run_code_is_refused_and_runs_nothing(model_bytes, tmp_path, where):
    control = tmp_path / "control"
    pickle.loads(pickle.dumps(_MakesMarker(control)))
    assert control.exists()  # the payload really runs code when unpickled

    marker = tmp_path / "marker"
    hostile = pickle.dumps({"svm.support_vectors": _MakesMarker(marker)})
    header, body = split(model_bytes)
    if where == "as the whole file":
        data = hostile
    elif where == "as the tensor data":
        data = model_bytes[: len(model_bytes) - len(body)] + hostile
    else:
        data = resealed(model_bytes, metadata={"model": hostile.decode("latin-1")})
    with pytest.raises(ModelFileError):
        load_model(write(tmp_path, data))
    assert not marker.exists(), "loading the model file executed code from it"


def test_the_lean_install_imports_no_pickle_torch_sklearn_or_scipy():
    # mavguard (daemon, replay, bench) and sitl_mock (mavguard-sim): what `pip install mavguard` runs;
    # scipy and filterpy are in the `train` extra (the Kalman filter and the quantiles are numpy's).
    # The one exception: replay's timeline PNG imports matplotlib inside the function that draws it.
    files = sorted((REPO / "mavguard").rglob("*.py")) + sorted((REPO / "sitl_mock").rglob("*.py"))
    assert len(files) > 20
    bad = {}
    for path in files:
        text = path.read_text()
        mods = imported_modules(text, ".".join(path.relative_to(REPO).with_suffix("").parts))
        hits = sorted(m for m in mods if m.split(".")[0] in ("pickle", "torch", "sklearn", "dill", "joblib", "matplotlib",
                                                                  "scipy", "filterpy"))
        if path.name == "report.py":
            top = {a.name for node in ast.parse(text).body if isinstance(node, ast.Import) for a in node.names}
            top |= {node.module for node in ast.parse(text).body if isinstance(node, ast.ImportFrom) and node.module}
            assert not any(m.startswith("matplotlib") for m in top), "report.py imports matplotlib at module level"
            hits = [m for m in hits if not m.startswith("matplotlib")]
        if hits:
            bad[path.name] = hits
    assert not bad, bad


_BLOCKED = """
import sys
class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("torch", "sklearn", "matplotlib", "scipy", "filterpy"):
            raise ImportError(f"{name} is blocked")
sys.meta_path.insert(0, Blocker())
"""

_DAEMON_PATH = _BLOCKED + """
import contextlib, io
from mavguard.cli import main
help_text = io.StringIO()
with contextlib.redirect_stdout(help_text):
    try:
        main(["run", "--help"])
    except SystemExit as exc:
        assert exc.code == 0, exc.code
assert "--model" in help_text.getvalue()

from mavguard.config import DaemonConfig
from mavguard.model import load_model
from mavguard.monitor import Decision, Monitor, MonitorSettings
model = load_model(sys.argv[1])
monitor = Monitor(model, MonitorSettings.of(DaemonConfig()))
vehicle, offboard = {"src_system": 1, "src_component": 1}, {"src_system": 255, "src_component": 190}
monitor.on_message({"mavpackettype": "HEARTBEAT", "type": 2, "autopilot": 12, "base_mode": 128,
                    "custom_mode": 6 << 16, "system_status": 4, **vehicle}, 0.0)
monitor.on_message({"mavpackettype": "ATTITUDE", "time_boot_ms": 0, "roll": 0.0, "pitch": 0.0, "yaw": 0.0,
                    "rollspeed": 0.0, "pitchspeed": 0.0, "yawspeed": 0.0, **vehicle}, 0.0)
def decide(p):
    out = monitor.on_message({"mavpackettype": "SET_ATTITUDE_TARGET", "time_boot_ms": 1, "target_system": 1,
                              "target_component": 1, "type_mask": 128, "q": [1.0, 0.0, 0.0, 0.0], "body_roll_rate": p,
                              "body_pitch_rate": 0.0, "body_yaw_rate": 0.0, "thrust": 0.5,
                              "thrust_body": [0.0, 0.0, 0.0], **offboard}, 0.01, "offboard")
    (d,) = [o for o in out if isinstance(o, Decision)]
    return d.action
from mavguard.replay import replay_log
replayed = replay_log(sys.argv[2], model)
assert replayed.samples["t_s"].size > 1000 and replayed.armed, "the replay read the log"
loaded = sorted({m.split(".")[0] for m in sys.modules} & {"torch", "sklearn", "matplotlib", "pickle", "scipy", "filterpy"})
print(decide(0.3), decide(3.8), loaded)
"""


@pytest.mark.integration
def test_the_daemon_and_replay_paths_work_with_torch_sklearn_and_scipy_unimportable(quadrotor_model_file):
    for mod in ("torch", "scipy"):
        blocked = subprocess.run([sys.executable, "-c", _BLOCKED + f"import {mod}"], capture_output=True, text=True, timeout=60)
        assert blocked.returncode != 0 and f"{mod} is blocked" in blocked.stderr  # the blocker works
    log = REPO / "tests" / "data" / "logs" / "copter30_2013_auto_flight.tlog"
    run = subprocess.run([sys.executable, "-c", _DAEMON_PATH, str(quadrotor_model_file), str(log)], capture_output=True,
                         text=True, timeout=240, cwd=REPO)
    assert run.returncode == 0, run.stderr
    forwarded, replaced, loaded = run.stdout.split(maxsplit=2)
    assert (forwarded, replaced) == ("forward", "replace")
    for mod in ("torch", "sklearn", "matplotlib", "scipy", "filterpy"):  # (pickle: the standard library may load it)
        assert mod not in loaded, loaded


# --- conversion from version 1 ------------------------------------------------------------------


def test_convert_writes_the_same_model_in_the_current_format(trained_qoi, tmp_path):
    problem, res, path = trained_qoi
    old = write_v1(res.model, tmp_path / "old.mgm")
    new = convert(old, tmp_path / "new.mgm")
    assert new.read_bytes() == path.read_bytes()  # exactly what save_model writes for the model
    loaded = load_model(new)
    test = problem.test_set[:1000]
    np.testing.assert_array_equal(loaded.critic_reward(test), res.model.critic_reward(test))
    np.testing.assert_array_equal(loaded.decision_function(test), res.model.decision_function(test))


def test_mavguard_train_convert_converts_in_place_and_refuses_a_current_file(trained, tmp_path, capsys):
    old = write_v1(trained[1].model, tmp_path / "m.mgm")
    assert train_main(["convert", str(old), str(old)]) == 0
    assert "format version 2" in capsys.readouterr().out
    assert old.read_bytes() == trained[3].read_bytes()
    assert train_main(["convert", str(old), str(tmp_path / "again.mgm")]) == 2
    assert "needs no conversion" in capsys.readouterr().err and not (tmp_path / "again.mgm").exists()


def test_a_version_1_file_from_before_qoi_critics_converts_to_a_reward_critic(trained, tmp_path):
    model = trained[1].model
    header = model.to_parts()[0]
    assert header["critic"].pop("output") == "reward"
    loaded = load_model(convert(write_v1(model, tmp_path / "old.mgm", header=header), tmp_path / "new.mgm"))
    assert loaded.critic.output == "reward"
    test = trained[0].test_set[:500]
    np.testing.assert_array_equal(loaded.critic_reward(test), model.critic_reward(test))


def test_a_damaged_version_1_file_is_not_converted(trained, tmp_path):
    data = bytearray(write_v1(trained[1].model, tmp_path / "old.mgm").read_bytes())
    data[len(data) // 2] ^= 1
    with pytest.raises(ModelFileError, match="checksum"):
        convert(write(tmp_path, bytes(data), "bad.mgm"), tmp_path / "new.mgm")
    assert not (tmp_path / "new.mgm").exists()


# --- the constraint set ----------------------------------------------------------------------


def test_require_accepts_the_models_own_inputs_qois_and_limits_in_any_order(quadrotor_model):
    env = quadrotor_model.envelope
    as_dicts = [{k: v for k, v in lim.as_dict().items() if k != "scale" or lim.kind == "min"} for lim in env.limits]
    quadrotor_model.require(quadrotor_model.box.names, env.qois)
    quadrotor_model.require(quadrotor_model.box.names, env.qois, env.limits[::-1])
    quadrotor_model.require(quadrotor_model.box.names, env.qois, as_dicts)


@pytest.mark.parametrize("change", ["a value", "a kind", "a scale", "one missing", "one more"])
def test_require_refuses_a_model_trained_for_another_constraint_set(quadrotor_model, change):
    limits = list(quadrotor_model.envelope.limits)
    first = limits[0]
    if change == "a value":
        limits[0] = Limit(first.qoi, first.kind, first.value * 0.9)
    elif change == "a kind":
        limits[0] = Limit(first.qoi, "min" if first.kind == "max" else "max", first.value, first.s)
    elif change == "a scale":
        limits[0] = Limit(first.qoi, first.kind, first.value, first.s * 2)
    elif change == "one missing":
        limits.pop()
    else:
        limits.append(Limit(first.qoi, first.kind, first.value * 0.5))
    with pytest.raises(ModelFileError, match="trained for the limits .* set for"):
        quadrotor_model.require(quadrotor_model.box.names, quadrotor_model.envelope.qois, limits)


def test_require_refuses_other_inputs_or_qois(quadrotor_model):
    names, qois = quadrotor_model.box.names, quadrotor_model.envelope.qois
    with pytest.raises(ModelFileError, match="do not match"):
        quadrotor_model.require(names[::-1], qois)
    with pytest.raises(ModelFileError, match="do not match"):
        quadrotor_model.require(names, qois[:2])
