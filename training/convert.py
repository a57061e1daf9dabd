"""``mavguard-train convert OLD NEW``: a version-1 model file rewritten in the current format.

Version 1 framed a JSON header and a ``torch.save`` payload (read here with
``torch.load(weights_only=True)``, the restricted unpickler; this is the one place left that reads
it) between ``b"MVGMODEL"``, a u16 version and a SHA-256. The converted file holds the same arrays,
bit for bit, and the same header; a file already in the current format is refused as it is.
``python -m training.convert OLD NEW`` does the same.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import struct
import sys
from pathlib import Path

from mavguard.errors import MavguardError, ModelFileError
from mavguard.model import EnvelopeModel, load_model, save_model
from mavguard.model_file import FORMAT_VERSION, V1_MAGIC

DESCRIPTION = (f"Rewrite a version-1 model file (a torch payload) in format version {FORMAT_VERSION}: the same arrays, "
               "bit for bit, and the same header; the new file is read back and compared before this returns.")


def read_v1(path) -> EnvelopeModel:
    """The model in a version-1 file, checked as version 1 checked it (framing, length, SHA-256)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ModelFileError(path, f"cannot read: {exc.strerror}") from None
    fixed = len(V1_MAGIC) + 6
    if not data.startswith(V1_MAGIC):
        raise ModelFileError(path, "not a version-1 mavguard model file (a current one needs no conversion)")
    if len(data) < fixed:
        raise ModelFileError(path, f"truncated ({len(data)} bytes)")
    version, hlen = struct.unpack_from("<HI", data, len(V1_MAGIC))
    if version != 1:
        raise ModelFileError(path, f"model format version {version}, not 1")
    if len(data) < fixed + hlen + 8 + 32:
        raise ModelFileError(path, f"truncated ({len(data)} bytes)")
    (plen,) = struct.unpack_from("<Q", data, fixed + hlen)
    end = fixed + hlen + 8 + plen
    if len(data) != end + 32:
        raise ModelFileError(path, f"truncated or padded: {len(data)} bytes where {end + 32} were written")
    if hashlib.sha256(data[:end]).digest() != data[end:]:
        raise ModelFileError(path, "checksum mismatch: the file was altered or damaged")
    try:
        header = json.loads(data[fixed: fixed + hlen])
    except ValueError as exc:
        raise ModelFileError(path, f"inconsistent contents: the header is not JSON ({exc})") from None
    try:
        import torch
    except ImportError:
        raise ModelFileError(path, "reading a version-1 file needs torch: pip install 'mavguard[train]'") from None
    try:
        tensors = torch.load(io.BytesIO(data[fixed + hlen + 8: end]), weights_only=True)
    except Exception as exc:  # weights_only refuses anything but tensors; say so, never run it
        raise ModelFileError(path, f"payload is not a plain tensor dict ({type(exc).__name__})") from None
    if not isinstance(tensors, dict) or not all(isinstance(v, torch.Tensor) for v in tensors.values()):
        raise ModelFileError(path, "payload is not a plain tensor dict")
    if not isinstance(header, dict):
        raise ModelFileError(path, "inconsistent contents: the header is not a JSON object")
    arrays = {str(k): v.numpy() for k, v in tensors.items()}
    return EnvelopeModel.from_parts(header, arrays, path)


def convert(old, new) -> Path:
    """Write the version-1 model ``old`` to ``new`` in the current format; returns ``new``.

    The written file is read back and must hold the same arrays (bit for bit) and header."""
    model = read_v1(old)
    out = save_model(model, new)
    header, arrays = model.to_parts()
    back_header, back_arrays = load_model(out).to_parts()
    same = header == back_header and arrays.keys() == back_arrays.keys() and all(
        arrays[k].shape == back_arrays[k].shape and arrays[k].tobytes() == back_arrays[k].tobytes() for k in arrays)
    if not same:  # pragma: no cover - a bug of save/load, not of the input
        raise ModelFileError(out, "the converted file does not read back as the original model")
    return out


def add_subcommand(sub) -> None:
    p = sub.add_parser("convert", help=f"rewrite a version-1 model file (torch payload) in format version {FORMAT_VERSION}",
                       description=DESCRIPTION)
    p.add_argument("old", help="the version-1 model file")
    p.add_argument("new", help="where to write the converted file (may be OLD itself)")
    p.set_defaults(func=cmd_convert)


def cmd_convert(args) -> int:
    out = convert(args.old, args.new)
    print(f"{args.old} (format version 1) -> {out} (format version {FORMAT_VERSION})")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.convert", description=DESCRIPTION)
    sub = ap.add_subparsers(dest="command", required=True)
    add_subcommand(sub)
    args = ap.parse_args(["convert", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except MavguardError as exc:
        print(f"mavguard-train convert: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
