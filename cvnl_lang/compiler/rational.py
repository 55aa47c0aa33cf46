"""Exact rational helpers shared by the obligation builders and the steps."""
from __future__ import annotations

from fractions import Fraction

import sympy as sp


def to_fraction(x) -> Fraction:
    """An exact sympy Rational (or int/Fraction) as a Fraction; anything inexact is an error."""
    if isinstance(x, Fraction):
        return x
    r = sp.Rational(x)
    if not isinstance(r, sp.Rational):
        raise ValueError(f"not an exact rational: {x}")
    return Fraction(int(r.p), int(r.q))


def sqrt_upper(x: Fraction) -> Fraction:
    """A rational r >= sqrt(x), close to it."""
    if x <= 0:
        return Fraction(0)
    r = Fraction(float(x) ** 0.5).limit_denominator(10 ** 12)
    while r * r < x:
        r = r * (1 + Fraction(1, 10 ** 9)) + Fraction(1, 10 ** 15)
    return r
