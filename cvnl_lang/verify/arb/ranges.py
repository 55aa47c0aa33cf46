"""The range of a source's feature over its certified box, in ball arithmetic: the one function that
both the reach steps (to relax a coupling, see ``compiler/passes/relax.sup_over_features``) and the
certificate checker (to re-derive the relaxed statement) call, so both obtain the same exact bounds
from the same box.

``feature_range(phi, box)`` returns exact rationals lo <= phi(x) <= hi for every x in the box:
the union of arb enclosures of phi over a uniform grid of sub-boxes (each closed box's float
bounds rounded outward), lo and hi being the exact ends of that union. Splitting makes the
enclosure of a periodic or curved feature (sin, cos, x^2 over a box around 0) tight: one ball over
[-1.2, 1.2] gives cos in [-0.2, 2.2], 64 pieces give [0.36, 1.0].
"""
from __future__ import annotations

import itertools
import math
from fractions import Fraction

import flint
import sympy as sp

from .evaluate import BoxEvaluator

PIECES_PER_FEATURE = 64   # sub-boxes in all (split evenly over the feature's variables)


def _down(q: Fraction) -> float:
    f = float(q)
    return f if Fraction(f) <= q else math.nextafter(f, -math.inf)


def _up(q: Fraction) -> float:
    f = float(q)
    return f if Fraction(f) >= q else math.nextafter(f, math.inf)


def _exact(x) -> Fraction:
    man, exp = x.man_exp()
    return Fraction(int(man)) * Fraction(2) ** int(exp)


def feature_range(phi: sp.Expr, box: dict) -> tuple[Fraction, Fraction] | None:
    """Exact bounds of ``phi`` over ``box`` ({symbol: (Fraction lo, Fraction hi)} holding every
    symbol phi reads), or None where no finite enclosure was found (e.g. a pole inside the box)."""
    syms = sorted(phi.free_symbols, key=str)
    if not syms:
        return None
    per_axis = max(1, round(PIECES_PER_FEATURE ** (1.0 / len(syms))))
    edges = []
    for s in syms:
        lo, hi = box[s]
        edges.append([Fraction(lo) + (Fraction(hi) - Fraction(lo)) * k / per_axis for k in range(per_axis + 1)])
    saved = flint.ctx.prec
    try:
        lower = upper = None
        for cell in itertools.product(range(per_axis), repeat=len(syms)):
            lo = [_down(edges[d][k]) for d, k in enumerate(cell)]
            hi = [_up(edges[d][k + 1]) for d, k in enumerate(cell)]
            X, _ = BoxEvaluator(syms, lo, hi, {}).eval(phi)
            if not X.is_finite():
                return None
            a, b = _exact(X.lower()), _exact(X.upper())
            lower = a if lower is None else min(lower, a)
            upper = b if upper is None else max(upper, b)
        return lower, upper
    finally:
        flint.ctx.prec = saved
