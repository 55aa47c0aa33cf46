"""Exact SMT-LIB numerals.

A rational prints as an exact decimal when its expansion terminates (denominator 2^a 5^b), else as
``(/ p.0 q.0)``; negatives as ``(- x)`` (no ``-1.0`` tokens: cvc5 rejects them, and the form is valid in every
dialect). Every literal carries a decimal point so that it is a Real in strictly typed solvers, and none uses an
exponent (z3 rejects ``1e-5``). A float64 prints as the exact decimal of its binary value (``Fraction(float)``).
"""
from __future__ import annotations

import math
from decimal import Decimal
from fractions import Fraction
from functools import lru_cache


def terminating_decimal(q: Fraction) -> str | None:
    """Exact decimal text of a non-negative rational, or None if its expansion does not terminate."""
    if q < 0:
        raise ValueError("expects a non-negative rational")
    d = q.denominator
    twos = fives = 0
    while d % 2 == 0:
        d //= 2
        twos += 1
    while d % 5 == 0:
        d //= 5
        fives += 1
    if d != 1:
        return None
    k = max(twos, fives)
    scaled = q.numerator * (10 ** k) // q.denominator  # exact: q * 10^k is an integer
    digits = str(scaled)
    if k == 0:
        return digits + ".0"
    digits = digits.rjust(k + 1, "0")
    return digits[:-k] + "." + digits[-k:]


def float_literal(x: float) -> str:
    return _float_literal(float(x) + 0.0)  # + 0.0: -0.0 prints as 0.0, as Fraction(-0.0) does


@lru_cache(maxsize=1 << 16)
def _float_literal(x: float) -> str:
    """real_literal of a finite float64, fast: Decimal(float) is the exact binary value, and its
    fixed-point text is the terminating decimal expansion (networks print thousands of weights,
    each several times; tests check the agreement with the Fraction path)."""
    if not math.isfinite(x):
        raise ValueError(f"not a finite float: {x!r}")
    if x < 0:
        return f"(- {_float_literal(-x)})"
    text = format(Decimal(x), "f")
    if "." not in text:
        return text + ".0"
    text = text.rstrip("0")
    return text + "0" if text.endswith(".") else text


def real_literal(q: Fraction | int | float) -> str:
    """An exact SMT-LIB Real term for q."""
    if isinstance(q, float):
        return float_literal(q)
    q = Fraction(q)
    if q < 0:
        return f"(- {real_literal(-q)})"
    dec = terminating_decimal(q)
    if dec is not None:
        return dec
    return f"(/ {q.numerator}.0 {q.denominator}.0)"


def precision_literal(text: str) -> str:
    """dReal's ``:precision`` value: a plain positive decimal with a decimal point ("1e-4" -> "0.0001")."""
    q = Fraction(text)
    if q <= 0:
        raise ValueError("precision must be positive")
    dec = terminating_decimal(q)
    if dec is None:
        raise ValueError(f"precision {text} has no finite decimal expansion")
    return dec
