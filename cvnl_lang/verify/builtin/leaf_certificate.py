"""Certificates of the built-in verifier: the leaves and tests of a finished search, packed in
the format that ``cvnl_lang.verify.bnb_format`` describes."""
from __future__ import annotations

from fractions import Fraction

import torch

from cvnl_lang.verify.bnb_format import FORMAT, SPLIT_RULE, encode_array


def make_certificate(ev, lo: torch.Tensor, hi: torch.Tensor, tests: torch.Tensor, bound: Fraction | None) -> dict:
    boxes = torch.stack([lo, hi], dim=2).reshape(lo.shape[0], 2 * lo.shape[1]).numpy()
    return {
        "format": FORMAT,
        "obligation": ev.ob.id,
        "variables": [str(v) for v in ev.variables],
        "root": [[float(a), float(b)] for a, b in zip(ev.root_lo.tolist(), ev.root_hi.tolist())],
        "split": SPLIT_RULE,
        "bound": None if bound is None else f"{bound.numerator}/{bound.denominator}",
        "leaves": encode_array(boxes),
        "tests": encode_array(tests.numpy()),
    }
