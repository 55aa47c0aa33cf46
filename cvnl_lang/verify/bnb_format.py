"""The certificate format of the built-in verifier (format ``cvnl.bnb/2``; ``cvnl.bnb/1`` is still read).

A certificate says: the root box (float64, containing the obligation's exact box) is covered by
the leaf boxes obtained by repeated bisection (rule ``split``: the longest edge normalised by the
root widths, first index on ties, at the float midpoint (lo + hi) * 0.5), and each leaf is closed
by its test: 0 = "goal" (goal's upper enclosure <= bound), k >= 1 = "region" (the enclosure of
region constraint k-1 misses its interval). ``bound`` is an exact rational string "p/q"; null
means every leaf is a region leaf (the region is empty).

``leaves`` (n x 2d: lo_1, hi_1, lo_2, hi_2, ... per row) and ``tests`` (n) are packed arrays:
``{"encoding": "zlib+base64", "dtype": "<f8" | "<i4", "shape": [...], "data": "..."}``, the
little-endian bytes deflated and base64-encoded, so every float is exact. Why packed: a run holds
a million leaves; as JSON numbers they cost seconds of encoding and pickling and tens of megabytes
of cache, packed a small fraction of both (bisection leaves share most mantissa bytes, so they
deflate well).
Format 1 held the same data as nested JSON lists (floats as Python's repr, which round-trips).

This module is free of torch: the arb re-check reads certificates with it.
"""
from __future__ import annotations

import base64
import binascii
import zlib

import numpy as np

FORMAT = "cvnl.bnb/2"
READABLE_FORMATS = ("cvnl.bnb/1", FORMAT)
SPLIT_RULE = "longest-normalised-edge/midpoint"
ENCODING = "zlib+base64"
_DTYPES = ("<f8", "<i4")


def encode_array(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a, dtype=np.dtype("<f8") if a.dtype.kind == "f" else np.dtype("<i4"))
    return {"encoding": ENCODING, "dtype": a.dtype.str, "shape": list(a.shape),
            "data": base64.b64encode(zlib.compress(a.tobytes(), 1)).decode("ascii")}


def decode_array(packed) -> np.ndarray:
    """A packed array (or a format-1 nested list) as a numpy array; ValueError when malformed."""
    if isinstance(packed, list):
        return np.asarray(packed)
    if not isinstance(packed, dict) or packed.get("encoding") != ENCODING or packed.get("dtype") not in _DTYPES:
        raise ValueError("not a packed array")
    shape = tuple(int(k) for k in packed["shape"])
    try:
        raw = zlib.decompress(base64.b64decode(packed["data"], validate=True))
    except (zlib.error, binascii.Error) as e:
        raise ValueError(f"packed array data: {e}") from None
    dtype = np.dtype(packed["dtype"])
    if len(raw) != dtype.itemsize * int(np.prod(shape, dtype=np.int64)):
        raise ValueError("packed array data does not match its shape")
    return np.frombuffer(raw, dtype=dtype).reshape(shape)


def leaf_boxes(cert: dict) -> np.ndarray:
    return decode_array(cert["leaves"])


def leaf_tests(cert: dict) -> np.ndarray:
    return decode_array(cert["tests"])


def leaf_count(cert: dict) -> int:
    """Leaves of a single certificate, without unpacking them."""
    leaves = cert.get("leaves")
    if isinstance(leaves, dict):
        return int(leaves["shape"][0])
    return len(leaves or [])
