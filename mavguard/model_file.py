"""The model file's bytes (what `mavguard.model.save_model` writes and `load_model` reads).

Format versions 2, 3 and 4 are a safetensors file (the documented format, written and read here by
hand: it is a few lines of struct and JSON, so the daemon's install needs no package for it; any
safetensors reader opens the file)::

    u64 little-endian N | N bytes of JSON header, space-padded to a multiple of 8 | tensor data

The header maps each array's name to ``{"dtype": "F64", "shape": [...], "data_offsets": [b, e]}``
(float64, little-endian, C order; sorted by name and laid out back to back in that order) and holds
mavguard's metadata in ``__metadata__``, whose values safetensors restricts to strings:

- ``format``: ``"mavguard-model"``; ``format_version``: ``"2"``, ``"3"`` or ``"4"``;
- ``model``: one JSON document: the input box, the envelope (QoIs and limits), the SVM's intercept
  and gamma (and its per-dimension ``scale`` where it is not all ones), the critic's shape,
  activation, output kind and output scaling, the error statistics, and ``meta`` (problem and its
  YAML path for a user problem, sampler, seed, runs, cost, training config);
- ``sha256``: hex SHA-256 of the header's canonical JSON without this entry, then the tensor data.

Any version may hold a sign gate (`mavguard.sign_gate`): ``"gate"`` in ``model`` and the arrays
``gate.inputs`` and ``gate.J.alpha``, ``gate.J.whiten``, ``gate.J.length_scale`` per QoI ``J``; a
reader from before it ignores them.

The versions differ only in the classifier. Version 2 holds one SVM: the arrays
``svm.support_vectors`` and ``svm.dual_coef``, and ``"svm": {"intercept", "gamma", "scale"?}`` in
``model``. Version 3 holds an SVM intersection (`mavguard.svm_model.SVMIntersection`, one SVM per
QoI): ``"svm": {"parts": [{"qoi", "intercept", "gamma", "scale"?}, ...]}`` and the arrays
``svm.K.support_vectors``, ``svm.K.dual_coef`` of each part ``K = 0, 1, ...``. A model with one
SVM is always written as version 2 (a reader of version 2 alone refuses version 3 by its number),
and a file whose classifier is not its version's is refused. Version 4 is either layout with a
``"warp": [[p...], [q...]]`` in the SVM's (or a part's) description: its inputs are warped
(`mavguard.svm_model.kumaraswamy_warp`) before the kernel, which a reader of versions 2 and 3 would
not do, so it refuses the file by its number.

The header must be byte for byte the canonical JSON (sorted keys, no spaces, ASCII) of what it
holds, so every changed byte is refused: by the checksum, or as a header not as written. Loading
executes nothing from the file (there is no pickle in it) and needs neither torch nor scikit-learn.
A version-1 file (``b"MVGMODEL"`` framing around a torch payload) is refused with the command that
converts it (``mavguard-train convert OLD NEW``, on a machine with the ``train`` extra).
"""

from __future__ import annotations

import hashlib
import json
import math
import struct

import numpy as np

from .errors import ModelFileError

FORMAT = "mavguard-model"
FORMAT_VERSION = 2
"""The version of a model with one SVM (and what `mavguard-train convert` writes)."""
FORMAT_VERSIONS = (2, 3, 4)
"""The versions this mavguard reads and writes: 3 holds an SVM intersection, 4 an SVM (or an
intersection) that warps its inputs (module docstring)."""
V1_MAGIC = b"MVGMODEL"
"""How a version-1 file starts (magic, u16 version, JSON header, torch payload, SHA-256)."""
CONVERT_HINT = "convert it with `mavguard-train convert OLD NEW` (on a machine with `pip install 'mavguard[train]'`)"
_MAX_HEADER = 100_000_000  # safetensors' own limit
_READS = "versions " + ", ".join(str(v) for v in FORMAT_VERSIONS[:-1]) + f" and {FORMAT_VERSIONS[-1]}"
_HOLDS = {2: "one SVM", 3: "an SVM intersection", 4: "an SVM of warped inputs"}


def _canonical(header: dict) -> bytes:
    return json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False).encode()


def _padded(text: bytes) -> bytes:
    return text + b" " * (-len(text) % 8)


def _digest(header: dict, data: bytes) -> str:
    """SHA-256 of the header's canonical JSON without the checksum, then the tensor data."""
    meta = {k: v for k, v in header["__metadata__"].items() if k != "sha256"}
    return hashlib.sha256(_canonical({**header, "__metadata__": meta}) + data).hexdigest()


def encode(description: dict, arrays: dict, version: int = FORMAT_VERSION) -> bytes:
    """The file of format ``version`` holding ``arrays`` (name → float64 array) and ``description``
    (a JSON-able dict). The same contents give the same bytes."""
    if version not in FORMAT_VERSIONS:
        raise ValueError(f"model format version {version} is not one of {FORMAT_VERSIONS}")
    header, chunks, offset = {}, [], 0
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name], dtype="<f8")
        header[name] = {"dtype": "F64", "shape": list(a.shape), "data_offsets": [offset, offset + a.nbytes]}
        chunks.append(a.tobytes())
        offset += a.nbytes
    data = b"".join(chunks)
    header["__metadata__"] = {"format": FORMAT, "format_version": str(version),
                              "model": json.dumps(description, sort_keys=True, allow_nan=False)}
    header["__metadata__"]["sha256"] = _digest(header, data)
    text = _padded(_canonical(header))
    return struct.pack("<Q", len(text)) + text + data


def decode(data: bytes, path="model") -> tuple[dict, dict]:
    """``(description, arrays)`` of a version-2, 3 or 4 file, checked (module docstring);
    ``ModelFileError`` naming ``path`` for anything else."""
    not_model = "not a mavguard model file (train one with `mavguard-train fit ... --out MODEL`)"
    if data.startswith(V1_MAGIC):
        version = struct.unpack_from("<H", data, len(V1_MAGIC))[0] if len(data) >= len(V1_MAGIC) + 2 else 1
        if version == 1:
            raise ModelFileError(path, f"model format version 1 (a torch payload); this mavguard reads {_READS}: "
                                       f"{CONVERT_HINT}")
        raise ModelFileError(path, f"model format version {version}; this mavguard reads {_READS}")
    if len(data) < 9:
        raise ModelFileError(path, f"{not_model}, or truncated: {len(data)} bytes")
    (n,) = struct.unpack_from("<Q", data)
    if data[8:9] != b"{" or n > _MAX_HEADER:
        raise ModelFileError(path, not_model)
    if len(data) < 8 + n:
        raise ModelFileError(path, f"truncated ({len(data)} bytes, the header alone is {8 + n})")
    raw = data[8:8 + n]
    try:
        header = json.loads(raw.decode("utf-8"))
    except (ValueError, RecursionError) as exc:
        raise ModelFileError(path, f"altered or damaged: the header is not JSON ({type(exc).__name__})") from None
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelFileError(path, f"{not_model}: a safetensors file without mavguard's metadata")
    version = meta.get("format_version")
    if version not in [str(v) for v in FORMAT_VERSIONS]:
        raise ModelFileError(path, f"model format version {version}; this mavguard reads {_READS}: use a matching "
                                   f"mavguard or retrain")
    try:
        canonical = _padded(_canonical(header))
    except ValueError:  # NaN or infinity in the header
        canonical = None
    if raw != canonical:
        raise ModelFileError(path, "checksum mismatch: the file was altered or damaged (its header is not as written)")
    body = data[8 + n:]
    spans = _spans(header, path)
    end = spans[-1][3] if spans else 0
    if len(body) != end:
        raise ModelFileError(path, f"{'truncated' if len(body) < end else 'padded'}: {len(body)} bytes of tensor data "
                                   f"where {end} were written")
    if not isinstance(meta.get("sha256"), str) or _digest(header, body) != meta["sha256"]:
        raise ModelFileError(path, "checksum mismatch: the file was altered or damaged")
    arrays = {name: np.frombuffer(body[b:e], "<f8").reshape(shape).astype(np.float64) for name, shape, b, e in spans}
    try:
        description = json.loads(meta["model"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(path, f"inconsistent contents: the model metadata is not JSON ({exc})") from None
    if not isinstance(description, dict):
        raise ModelFileError(path, "inconsistent contents: the model metadata is not a JSON object")
    holds = _holds(description.get("svm"))
    if version != str(holds):
        raise ModelFileError(path, f"model format version {version}; but it holds {_HOLDS[holds]}, which version "
                                   f"{holds} holds: the file was altered or written wrongly")
    return description, arrays


def _holds(svm) -> int:
    """The version whose classifier the ``"svm"`` description is (module docstring)."""
    if not isinstance(svm, dict):
        return 2
    parts = svm.get("parts")
    if "warp" in svm or (isinstance(parts, list) and any(isinstance(p, dict) and "warp" in p for p in parts)):
        return 4
    return 3 if "parts" in svm else 2


def _spans(header: dict, path) -> list:
    """``(name, shape, begin, end)`` of each array: float64, back to back in name order from 0."""
    spans, offset = [], 0
    for name in sorted(k for k in header if k != "__metadata__"):
        entry = header[name]
        ok = isinstance(entry, dict) and set(entry) == {"dtype", "shape", "data_offsets"} and entry["dtype"] == "F64"
        shape, offsets = (entry.get("shape"), entry.get("data_offsets")) if ok else (None, None)
        if not (_naturals(shape) and _naturals(offsets) and len(offsets) == 2 and offsets[0] == offset
                and offsets[1] - offsets[0] == 8 * math.prod(shape)):
            raise ModelFileError(path, f"altered or damaged: the tensor table entry {name!r} is not a float64 array "
                                       f"at offset {offset}")
        spans.append((name, tuple(shape), offsets[0], offsets[1]))
        offset = offsets[1]
    return spans


def _naturals(value) -> bool:
    """A JSON list of non-negative integers."""
    return isinstance(value, list) and all(type(i) is int and i >= 0 for i in value)
