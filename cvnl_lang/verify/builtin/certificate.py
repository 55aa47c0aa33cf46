"""Certificates of the built-in verifier (format ``cvnl.bnb/1``).

A certificate says: the root box (float64, containing the obligation's exact box) is covered by
the leaf boxes obtained by repeated bisection (rule ``split``: the longest edge normalised by the
root widths, first index on ties, at the float midpoint (lo + hi) * 0.5), and each leaf is closed
by its test: 0 = "goal" (goal's upper enclosure <= bound), k >= 1 = "region" (the enclosure of
region constraint k-1 misses its interval). ``bound`` is an exact rational string "p/q"; null
means every leaf is a region leaf (the region is empty). Floats are JSON numbers that round-trip
exactly (Python's repr).
"""
from __future__ import annotations

from fractions import Fraction

import torch

FORMAT = "cvnl.bnb/1"
SPLIT_RULE = "longest-normalised-edge/midpoint"


def make_certificate(ev, lo: torch.Tensor, hi: torch.Tensor, tests: torch.Tensor, bound: Fraction | None) -> dict:
    boxes = torch.stack([lo, hi], dim=2).reshape(lo.shape[0], -1).tolist()
    return {
        "format": FORMAT,
        "obligation": ev.ob.id,
        "variables": [str(v) for v in ev.variables],
        "root": [[float(a), float(b)] for a, b in zip(ev.root_lo.tolist(), ev.root_hi.tolist())],
        "split": SPLIT_RULE,
        "bound": None if bound is None else f"{bound.numerator}/{bound.denominator}",
        "leaves": boxes,            # each [lo_1, hi_1, lo_2, hi_2, ...]
        "tests": [int(t) for t in tests.tolist()],
    }
