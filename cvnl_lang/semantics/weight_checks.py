"""Shape and value checks of pre-trained network weights, without importing numpy or torch for
.npz/.npy.

A network is read as its 2-D weight matrices in file order; they must chain
(h1 x n), (h2 x h1), ..., (1 x hk), with n the subsystem dimension (torch's Linear layout).
Every floating-point entry must be finite: a nan or inf weight makes every bound computed from
the network meaningless.
"""
from __future__ import annotations

import math
import re
import struct
import sys
import zipfile
from array import array
from pathlib import Path

_SHAPE = re.compile(rb"'shape'\s*:\s*\(([^)]*)\)")
_DESCR = re.compile(rb"'descr'\s*:\s*'([<>|=]?)f([248])'")
# arrays larger than this are left to the trainer and verifier, which load them anyway
MAX_CHECKED_ARRAY_BYTES = 16 * 2 ** 20


def _npy_shape(header: bytes) -> tuple[int, ...] | None:
    m = _SHAPE.search(header)
    if m is None:
        return None
    parts = [p.strip() for p in m.group(1).split(b",") if p.strip()]
    try:
        return tuple(int(p) for p in parts)
    except ValueError:
        return None


def _read_npy_header(data: bytes) -> bytes:
    if not data.startswith(b"\x93NUMPY") or len(data) < 10:
        raise ValueError("not a .npy array")
    major = data[6]
    if major == 1:
        n = int.from_bytes(data[8:10], "little")
        return data[10:10 + n]
    n = int.from_bytes(data[8:12], "little")
    return data[12:12 + n]


def _shapes(path: Path, fmt: str) -> list[tuple[str, tuple[int, ...]]]:
    if fmt == "npz":
        out = []
        with zipfile.ZipFile(path) as z:
            for name in z.namelist():
                with z.open(name) as fh:
                    shape = _npy_shape(_read_npy_header(fh.read(4096)))
                if shape is not None:
                    out.append((name, shape))
        return out
    if fmt == "dir":
        out = []
        for p in sorted(path.glob("*.npy")):
            with p.open("rb") as fh:
                shape = _npy_shape(_read_npy_header(fh.read(4096)))
            if shape is not None:
                out.append((p.name, shape))
        return out
    import torch  # only for .pt files: they are torch pickles

    obj = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict):
        raise ValueError("expected a state_dict")
    return [(k, tuple(v.shape)) for k, v in obj.items() if hasattr(v, "shape")]


def _npy_payload(data: bytes) -> tuple[bytes, bytes]:
    """(header, payload) of a whole .npy file."""
    if not data.startswith(b"\x93NUMPY") or len(data) < 10:
        raise ValueError("not a .npy array")
    if data[6] == 1:
        start = 10 + int.from_bytes(data[8:10], "little")
    else:
        start = 12 + int.from_bytes(data[8:12], "little")
    return data[:start], data[start:]


def _floats_finite(header: bytes, payload: bytes) -> bool:
    """False when a float array (f2, f4 or f8) holds a nan or an inf; True for other dtypes."""
    m = _DESCR.search(header)
    if m is None:
        return True
    order = {b"<": "<", b">": ">"}.get(m.group(1), "=")
    size = int(m.group(2))
    payload = payload[:len(payload) - len(payload) % size]
    if size == 2:  # no array typecode for half floats
        return all(math.isfinite(v) for (v,) in struct.iter_unpack(order + "e", payload))
    values = array("f" if size == 4 else "d", payload)
    if order != "=" and order != ("<" if sys.byteorder == "little" else ">"):
        values.byteswap()
    return all(map(math.isfinite, values))


def weight_values_problem(path: Path, fmt: str) -> str | None:
    """None if every floating-point weight is finite (or cannot be read here), else which are not."""
    try:
        bad = []
        if fmt == "npz":
            with zipfile.ZipFile(path) as z:
                for info in z.infolist():
                    if info.file_size <= MAX_CHECKED_ARRAY_BYTES:
                        if not _floats_finite(*_npy_payload(z.read(info))):
                            bad.append(info.filename.removesuffix(".npy"))
        elif fmt == "dir":
            for p in sorted(path.glob("*.npy")):
                if p.stat().st_size <= MAX_CHECKED_ARRAY_BYTES and not _floats_finite(*_npy_payload(p.read_bytes())):
                    bad.append(p.stem)
        else:
            import torch

            obj = torch.load(path, map_location="cpu", weights_only=True)
            if isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
                obj = obj["state_dict"]
            if isinstance(obj, dict):
                bad = [k for k, v in obj.items()
                       if hasattr(v, "is_floating_point") and v.is_floating_point() and not bool(torch.isfinite(v).all())]
    except Exception:  # unreadable files are reported by the shape check
        return None
    if not bad:
        return None
    return f"{', '.join(bad)} {'has' if len(bad) == 1 else 'have'} nan or inf entries"


def weight_shapes_problem(path: Path, fmt: str, dim: int, hidden: list[int] | None) -> str | None:
    """None if the weights fit a network R^dim -> R (with the given hidden widths), else why not."""
    try:
        shapes = _shapes(path, fmt)
    except ImportError:
        return None  # torch absent: the trainer/verifier will check when it loads the file
    except Exception as e:  # corrupt file of any kind: report, don't crash
        return f"cannot read it ({type(e).__name__}: {e})"
    mats = [(k, s) for k, s in shapes if len(s) == 2]
    if not mats:
        return "no weight matrices found"
    found = " -> ".join(f"{s[0]}x{s[1]}" for _, s in mats)
    if mats[0][1][1] != dim:
        return f"the first layer takes {mats[0][1][1]} inputs, the subsystem has {dim} states (layers: {found})"
    for (_, a), (_, b) in zip(mats, mats[1:]):
        if b[1] != a[0]:
            return f"layers do not chain (layers: {found})"
    if mats[-1][1][0] != 1:
        return f"the last layer has {mats[-1][1][0]} outputs, expected 1 (layers: {found})"
    widths = [s[0] for _, s in mats[:-1]]
    if hidden is not None and widths != hidden:
        return f"hidden widths are {widths}, the model says {hidden}"
    return None
