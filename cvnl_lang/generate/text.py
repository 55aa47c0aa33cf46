"""Shared text helpers for the generators: exact decimals and wrapped list literals."""
from __future__ import annotations

from fractions import Fraction

NEURAL_BLOCK = """  lyapunov neural {
    hidden = [30, 30]
    activation = tanh
    zubov { alpha = 0.1; psi = alpha * (1 + W) * norm2(x) }
    preset = fast
  }
"""


def decimal(value: Fraction, digits: int = 2) -> str:
    """An exact decimal string for a value with at most ``digits`` decimals (as drawn)."""
    scaled = value * 10 ** digits
    if scaled.denominator != 1:
        raise ValueError(f"{value} has more than {digits} decimals")
    n = int(scaled)
    sign, n = ("-" if n < 0 else ""), abs(n)
    whole, frac = divmod(n, 10 ** digits)
    frac_text = f"{frac:0{digits}d}".rstrip("0")
    return f"{sign}{whole}" + (f".{frac_text}" if frac_text else "")


def wrapped_list(items: list[str], indent: str, per_line: int = 10) -> str:
    """``[a, b, ...]`` broken after every ``per_line`` items, continuation lines indented."""
    if not items:
        return "[]"
    lines = [", ".join(items[k:k + per_line]) for k in range(0, len(items), per_line)]
    return "[" + (",\n" + indent + " ").join(lines) + "]"


def draw_cents(rng, lo_cents: int, hi_cents: int) -> Fraction:
    """A uniform draw from {lo, ..., hi} / 100, as an exact Fraction."""
    return Fraction(rng.randint(lo_cents, hi_cents), 100)


def canonical(text: str) -> str:
    """The text in `cvnlc fmt`'s canonical form, so generated files can ship as examples."""
    from cvnl_lang.syntax.parser import parse_text
    from cvnl_lang.syntax.unparse import format_module
    return format_module(parse_text(text))
