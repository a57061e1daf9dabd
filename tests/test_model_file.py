"""The model file (mavguard/model.py): a trained envelope survives save -> load unchanged, and
anything else (tampered, truncated, another version, not a model, a payload that would run code)
is refused with ModelFileError and executes nothing."""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import struct

import numpy as np
import pytest
import torch

from mavguard.errors import ModelFileError
from mavguard.model import FORMAT_VERSION, MAGIC, EnvelopeModel, load_model, save_model
from training.problems import get_problem
from training.samplers import make_sampler
from training.trainer import TrainConfig, fit

FIXED = len(MAGIC) + 6  # magic, u16 version, u32 header length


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


def regions(data: bytes) -> dict:
    """Byte ranges of the file's fields."""
    (hlen,) = struct.unpack_from("<I", data, len(MAGIC) + 2)
    (plen,) = struct.unpack_from("<Q", data, FIXED + hlen)
    end = FIXED + hlen + 8 + plen
    assert len(data) == end + 32
    return {
        "magic": (0, len(MAGIC)),
        "version": (len(MAGIC), len(MAGIC) + 2),
        "header_length": (len(MAGIC) + 2, FIXED),
        "header": (FIXED, FIXED + hlen),
        "payload_length": (FIXED + hlen, FIXED + hlen + 8),
        "payload": (FIXED + hlen + 8, end),
        "checksum": (end, end + 32),
    }


def resealed(data: bytes, *, version: int | None = None, header: bytes | None = None,
             payload: bytes | None = None) -> bytes:
    """The file with some fields replaced and a valid checksum over the result."""
    r = regions(data)
    v = struct.unpack_from("<H", data, len(MAGIC))[0] if version is None else version
    h = data[slice(*r["header"])] if header is None else header
    p = data[slice(*r["payload"])] if payload is None else payload
    body = MAGIC + struct.pack("<HI", v, len(h)) + h + struct.pack("<Q", len(p)) + p
    return body + hashlib.sha256(body).digest()


def write(tmp_path, data: bytes, name="m.mgm"):
    path = tmp_path / name
    path.write_bytes(data)
    return path


# --- round trip ---------------------------------------------------------------------------------


def test_decision_function_survives_save_and_load(trained):
    problem, res, _, path = trained
    loaded = load_model(path)
    test = problem.test_set
    expected = res.classifier.decision_function(problem.box.to_unit(test))
    np.testing.assert_allclose(loaded.decision_function(test), expected, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(loaded.decision_function(test), res.model.decision_function(test))
    np.testing.assert_array_equal(loaded.svm.support_vectors, res.classifier.support_vectors_)
    np.testing.assert_array_equal(loaded.svm.dual_coef, res.classifier.dual_coef_[0])
    assert loaded.svm.intercept == res.classifier.intercept_[0] and loaded.svm.gamma == res.classifier._gamma


def test_critic_survives_save_and_load(trained):
    problem, res, sampler, path = trained
    loaded = load_model(path)
    test = problem.test_set
    np.testing.assert_array_equal(loaded.critic_reward(test), res.model.critic_reward(test))
    torch_rbar = sampler.sac.predict_reward(problem.box.to_unit(test))
    np.testing.assert_allclose(loaded.critic_reward(test), torch_rbar, rtol=0, atol=1e-9)


def test_a_qoi_critic_survives_save_and_load_and_applies_the_limits(trained_qoi):
    problem, res, path = trained_qoi
    loaded = load_model(path)
    assert loaded.critic.output == res.model.critic.output == "qoi"
    test = problem.test_set[:2000]
    np.testing.assert_array_equal(loaded.critic_reward(test), res.model.critic_reward(test))
    q = loaded.critic.qois(problem.box.to_unit(test))
    assert q.shape == (len(test), 3)
    np.testing.assert_allclose(loaded.critic_reward(test), -np.abs(problem.envelope.f_hat(q)), rtol=0, atol=1e-12)
    # 60 uniform noisy runs already put the estimated QoIs near the truth (the phi_dot QoI is an input)
    assert np.median(np.abs(q[:, 1] - problem.truth(test)[:, 1])) < 0.3


def test_a_model_file_from_before_qoi_critics_still_loads_as_a_reward_critic(trained, tmp_path):
    data = trained[3].read_bytes()
    r = regions(data)
    header = json.loads(data[slice(*r["header"])])
    assert header["critic"].pop("output") == "reward"
    old = write(tmp_path, resealed(data, header=json.dumps(header, sort_keys=True).encode()))
    loaded = load_model(old)
    assert loaded.critic.output == "reward"
    test = trained[0].test_set[:500]
    np.testing.assert_array_equal(loaded.critic_reward(test), trained[1].model.critic_reward(test))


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


def test_saving_is_deterministic(trained, tmp_path):
    _, res, _, path = trained
    again = save_model(res.model, tmp_path / "again.mgm")
    assert again.read_bytes() == path.read_bytes()


# --- refused: tampered, truncated, wrong version, not a model ---------------------------------


def _positions(lo: int, hi: int, k: int, rng) -> list:
    inner = rng.integers(lo, hi, size=min(k, hi - lo)).tolist()
    return sorted({lo, hi - 1, *inner})


@pytest.mark.parametrize("region", ["header", "payload", "checksum"])
def test_a_tampered_byte_is_refused_as_a_checksum_mismatch(model_bytes, tmp_path, region):
    lo, hi = regions(model_bytes)[region]
    rng = np.random.default_rng(sum(map(ord, region)))
    for pos in _positions(lo, hi, 40, rng):
        for flip in (0x01, 0xFF):
            data = bytearray(model_bytes)
            data[pos] ^= flip
            with pytest.raises(ModelFileError, match="checksum"):
                load_model(write(tmp_path, bytes(data)))


@pytest.mark.parametrize("region", ["magic", "version", "header_length", "payload_length"])
def test_a_tampered_byte_in_the_framing_is_refused(model_bytes, tmp_path, region):
    lo, hi = regions(model_bytes)[region]
    for pos in range(lo, hi):
        for flip in (0x01, 0x80):
            data = bytearray(model_bytes)
            data[pos] ^= flip
            with pytest.raises(ModelFileError):
                load_model(write(tmp_path, bytes(data)))


@pytest.mark.parametrize("keep", ["inside header", "inside payload", "all but the last byte"])
def test_a_truncated_file_is_refused(model_bytes, tmp_path, keep):
    r = regions(model_bytes)
    n = {"inside header": r["header"][0] + 10, "inside payload": (r["payload"][0] + r["payload"][1]) // 2,
         "all but the last byte": len(model_bytes) - 1}[keep]
    with pytest.raises(ModelFileError, match="truncated"):
        load_model(write(tmp_path, model_bytes[:n]))


@pytest.mark.parametrize("n", [len(MAGIC), len(MAGIC) + 1, FIXED - 1, FIXED])
def test_a_file_cut_right_after_the_magic_is_called_truncated(model_bytes, tmp_path, n):
    # It starts like a model file; "not a mavguard model file" would send the user the wrong way.
    with pytest.raises(ModelFileError, match="truncated"):
        load_model(write(tmp_path, model_bytes[:n]))


def test_a_padded_file_is_refused(model_bytes, tmp_path):
    with pytest.raises(ModelFileError, match="padded"):
        load_model(write(tmp_path, model_bytes + b"\0"))


@pytest.mark.parametrize("version", [0, FORMAT_VERSION + 1, 65535])
def test_another_format_version_is_refused(model_bytes, tmp_path, version):
    data = resealed(model_bytes, version=version)  # checksum valid: only the version is wrong
    with pytest.raises(ModelFileError, match="version") as info:
        load_model(write(tmp_path, data))
    assert str(version) in str(info.value)


def test_reseal_helper_reproduces_the_file(model_bytes):
    assert resealed(model_bytes) == model_bytes  # so the refusals above are about the one change


@pytest.mark.parametrize("kind", ["empty", "text", "torch checkpoint", "json", "directory", "missing"])
def test_a_non_model_file_is_refused(tmp_path, kind):
    path = tmp_path / "thing"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("hello, I am not a model\n")
    elif kind == "torch checkpoint":
        torch.save({"svm.support_vectors": torch.zeros(2, 2)}, path)
    elif kind == "json":
        path.write_text('{"svm": {"intercept": 0.0, "gamma": 1.0}}')
    elif kind == "directory":
        path.mkdir()
    with pytest.raises(ModelFileError):
        load_model(path)


# --- loading executes nothing from the file ---------------------------------------------------


class _MakesMarker:
    """Unpickling this calls ``os.mkdir(marker)``: what a hostile model file would do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def _hostile_payload(kind: str, marker) -> bytes:
    if kind == "plain pickle":
        return pickle.dumps({"svm.support_vectors": _MakesMarker(marker)}, protocol=2)
    buf = io.BytesIO()
    torch.save({"svm.support_vectors": _MakesMarker(marker)}, buf)  # torch's zip format
    return buf.getvalue()


@pytest.mark.parametrize("kind", ["plain pickle", "torch zip"])
def test_a_payload_that_would_run_code_is_refused_and_runs_nothing(model_bytes, tmp_path, kind):
    # The control: without weights_only this payload really runs code.
    control = tmp_path / "control"
    if kind == "plain pickle":
        pickle.loads(_hostile_payload(kind, control))
    else:
        torch.load(io.BytesIO(_hostile_payload(kind, control)), weights_only=False)
    assert control.exists()

    marker = tmp_path / "marker"
    path = write(tmp_path, resealed(model_bytes, payload=_hostile_payload(kind, marker)))
    try:
        load_model(path)
        outcome = "loaded"
    except ModelFileError:
        outcome = "refused"
    except Exception as exc:  # noqa: BLE001 - reported below, after the marker check
        outcome = f"{type(exc).__name__} escaped load_model instead of ModelFileError"
    assert not marker.exists(), "loading the model file executed code from it"
    assert outcome == "refused"


def _tensor_file(obj) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


@pytest.mark.parametrize("kind", ["empty", "garbage", "a list of tensors", "a non-tensor value", "tensors missing"])
def test_a_sealed_payload_that_is_not_the_tensor_dict_is_refused(model_bytes, tmp_path, kind):
    payload = {
        "empty": b"",
        "garbage": b"\x80\x02this is not a tensor file at all",
        "a list of tensors": _tensor_file([torch.zeros(2)]),
        "a non-tensor value": _tensor_file({"svm.support_vectors": 3, "svm.dual_coef": torch.zeros(1)}),
        "tensors missing": _tensor_file({"other": torch.zeros(2)}),
    }[kind]
    with pytest.raises(ModelFileError):
        load_model(write(tmp_path, resealed(model_bytes, payload=payload)))


@pytest.mark.parametrize("header", [b"not json", b"[1, 2, 3]", b'{"svm": {}}'])
def test_a_sealed_header_that_is_not_a_model_header_is_refused(model_bytes, tmp_path, header):
    with pytest.raises(ModelFileError, match="inconsistent"):
        load_model(write(tmp_path, resealed(model_bytes, header=header)))
