"""Compile-time values and exact arithmetic (Fractions only; no floats, no sympy).

A parameter or loop variable is a :class:`Const`: an IR expression tree of numbers (kept as
written, so ``mu = 1.25`` lowers to ``Num("1.25")``) together with its exact value when that is a
rational number (``None`` for e.g. ``sin(1)``). Lists are :class:`ListVal`. Anything that
mentions a state is a :class:`Sym` (an IR expression).
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from fractions import Fraction
from functools import lru_cache
from typing import Union

from cvnl_lang import functions
from cvnl_lang.compiler import ir

# Exponents and literal sizes above these are not evaluated exactly: a fuzzer's `9^9^9` or
# `1e999999999` must not hang the checker.
MAX_EXACT_EXPONENT = 64
MAX_LITERAL_EXPONENT = 400
MAX_BITS = 4096

# Limits of the language (E214). Training, simulation and parts of the verifier compute in
# floating point, so every number and constant must be a finite double that does not round to 0.
# The SMT-LIB printer expands x^n into n factors, 64 at most, and the local-stability obligations
# hold squares of the Jacobian's entries, of degree 2(d - 1) for an equation of degree d: hence
# constant exponents up to 64 and equations and coupling terms of degree up to 32.
MAX_LITERAL_LENGTH = 100       # characters of one numeric literal (digits, point and exponent)
FLOAT_MAX = Fraction(sys.float_info.max)
FLOAT_MIN = Fraction(sys.float_info.min)  # the smallest positive normal double
MAX_EXPONENT = 64              # |n| in a power x^n with a constant n
MAX_DEGREE = 32                # degree of an equation or coupling term in the states
MAX_DOMAIN_BOUND = 10 ** 6     # |lo|, |hi| of a state domain: the verifier works on scaled boxes


@dataclass(frozen=True)
class Const:
    expr: ir.Expr
    value: Fraction | None
    # a floating-point value when `value` is None (not rational, e.g. exp(3)), for range checks only
    approx: float | None = field(default=None, compare=False)


@dataclass(frozen=True)
class ListVal:
    items: tuple["Value", ...]


@dataclass(frozen=True)
class Sym:
    expr: ir.Expr


Value = Union[Const, ListVal, Sym]


def fraction_text(q: Fraction) -> str:
    """Exact text of a rational: a terminating decimal when there is one, else ``p/q``."""
    if q.denominator == 1:
        return str(q.numerator)
    d, twos, fives = q.denominator, 0, 0
    while d % 2 == 0:
        d //= 2
        twos += 1
    while d % 5 == 0:
        d //= 5
        fives += 1
    if d != 1:
        return f"{q.numerator}/{q.denominator}"
    digits = max(twos, fives)
    scaled = abs(q.numerator) * (10 ** digits) // q.denominator
    sign = "-" if q < 0 else ""
    s = str(scaled).rjust(digits + 1, "0")
    return f"{sign}{s[:-digits]}.{s[-digits:]}"


@lru_cache(maxsize=4096)
def literal_value(text: str) -> Fraction | None:
    """The exact value of a numeric literal, or None when its exponent is absurdly large."""
    low = text.lower()
    if "e" in low:
        exp = int(low.split("e", 1)[1])
        if abs(exp) > MAX_LITERAL_EXPONENT:
            return None
    return Fraction(text)


def in_float_range(q: Fraction) -> bool:
    """q is 0 or a normal double's magnitude: it neither overflows nor rounds to 0."""
    return q == 0 or FLOAT_MIN <= abs(q) <= FLOAT_MAX


def magnitude_text(q: Fraction) -> str:
    """`1e+400`-style order of magnitude of a nonzero rational (exact for any size)."""
    exp10 = math.floor(math.log10(abs(q.numerator)) - math.log10(q.denominator))
    return f"about 1e{exp10:+d}"


FLOAT_RANGE_TEXT = "nonzero magnitudes must lie between 2.2e-308 and 1.8e308 (the range of a double)"


def literal_problem(text: str) -> str | None:
    """Why a numeric literal is not allowed, or None."""
    if len(text) > MAX_LITERAL_LENGTH:
        return f"a number of {len(text):,} characters: numbers are limited to {MAX_LITERAL_LENGTH}"
    v = literal_value(text)
    if v is None or not in_float_range(v):
        return f"number {text} is out of range: {FLOAT_RANGE_TEXT}"
    return None


def const_problem(c: Const) -> str | None:
    """Why a computed constant is not allowed (it overflows or is undefined in floating point)."""
    if c.value is not None:
        if in_float_range(c.value):
            return None
        return f"this constant is {magnitude_text(c.value)}: {FLOAT_RANGE_TEXT}"
    if c.approx is None or math.isfinite(c.approx):
        return None
    if math.isnan(c.approx):
        return "this constant is undefined (not a real number)"
    return "this constant overflows: it is beyond 1.8e308, the largest double"


def approx(c: Const) -> float | None:
    if c.value is not None:
        try:
            return float(c.value)
        except OverflowError:
            return math.copysign(math.inf, c.value)
    return c.approx


def approx_apply(op: str, *args: float | None) -> float | None:
    """A float for `op` applied to approximate constants: inf on overflow, nan where undefined."""
    if any(a is None for a in args):
        return None
    try:
        if op == "neg":
            return -args[0]
        if op == "+":
            return args[0] + args[1]
        if op == "-":
            return args[0] - args[1]
        if op == "*":
            return args[0] * args[1]
        if op == "/":
            return args[0] / args[1]
        if op == "^":
            r = args[0] ** args[1]
            return r if isinstance(r, float) else math.nan  # a negative base to a fractional power
        return float(functions.python_function(op)(args[0]))
    except OverflowError:
        return math.inf
    except (ValueError, ZeroDivisionError):
        return math.nan


def value_text(c: Const) -> str:
    """The text stored in the IR for a parameter: the literal as written when it is one."""
    if isinstance(c.expr, ir.Num):
        return c.expr.text
    if c.value is not None:
        return fraction_text(c.value)
    return ir_text(c.expr)  # not rational (e.g. sin(1)): the exact expression, as text


def ir_text(e: ir.Expr) -> str:
    """Fully parenthesised text of a constant IR expression: `sin(1)`, `(2 * sqrt(2))`."""
    if isinstance(e, ir.Num):
        return e.text
    if isinstance(e, ir.Var):
        return f"{e.subsystem}.{e.state}"
    if isinstance(e, ir.Neg):
        return f"(-{ir_text(e.arg)})"
    if isinstance(e, ir.Bin):
        return f"({ir_text(e.left)} {e.op} {ir_text(e.right)})"
    if isinstance(e, ir.Pow):
        return f"({ir_text(e.base)}^{ir_text(e.exponent)})"
    if isinstance(e, ir.Call):
        return f"{e.fn}({', '.join(ir_text(a) for a in e.args)})"
    raise TypeError(e)


def negate_num_text(text: str) -> str:
    return text[1:] if text.startswith("-") else "-" + text


def _small(q: Fraction) -> bool:
    return q.numerator.bit_length() <= MAX_BITS and q.denominator.bit_length() <= MAX_BITS


def exact_pow(base: Fraction, exponent: Fraction) -> Fraction | None:
    """base^exponent when it is rational and cheap to compute, else None."""
    if exponent.denominator != 1:
        if base == 0 and exponent > 0:
            return Fraction(0)
        if base == 1:
            return Fraction(1)
        return None
    n = exponent.numerator
    if abs(n) > MAX_EXACT_EXPONENT or not _small(base):
        return None
    if base == 0 and n < 0:
        raise ZeroDivisionError("0 to a negative power")
    return base ** n


def _isqrt_exact(n: int) -> int | None:
    import math
    if n < 0:
        return None
    r = math.isqrt(n)
    return r if r * r == n else None


def exact_call(fn: str, x: Fraction) -> Fraction | None:
    """Functions at the points where their value is rational (sin 0 = 0, exp 0 = 1, ...)."""
    if fn == "abs":
        return abs(x)
    if fn == "log":
        if x <= 0:
            raise ZeroDivisionError("log of a non-positive number")
        return Fraction(0) if x == 1 else None
    if fn == "sqrt":
        if x < 0:
            raise ZeroDivisionError("sqrt of a negative number")
        if not _small(x):
            return None
        p, q = _isqrt_exact(x.numerator), _isqrt_exact(x.denominator)
        return Fraction(p, q) if p is not None and q is not None else None
    row = functions.BY_NAME.get(fn)
    return Fraction(row.at_zero) if row is not None and row.at_zero is not None and x == 0 else None


def eval_at_origin(e: ir.Expr) -> Fraction | None:
    """The exact value of an IR expression with every state set to 0; None when not rational
    (or not decidable without a CAS). Raises ZeroDivisionError when undefined there."""
    if isinstance(e, ir.Num):
        return literal_value(e.text)
    if isinstance(e, ir.Var):
        return Fraction(0)
    if isinstance(e, ir.Neg):
        v = eval_at_origin(e.arg)
        return None if v is None else -v
    if isinstance(e, ir.Bin):
        a, b = eval_at_origin(e.left), eval_at_origin(e.right)
        if e.op == "*" and (a == 0 or b == 0):
            if (a == 0 and b is not None) or (b == 0 and a is not None) or a == 0 or b == 0:
                return Fraction(0)
        if a is None or b is None:
            return None
        if not (_small(a) and _small(b)):
            return None
        if e.op == "+":
            return a + b
        if e.op == "-":
            return a - b
        if e.op == "*":
            return a * b
        if b == 0:
            raise ZeroDivisionError("division by zero")
        return a / b
    if isinstance(e, ir.Pow):
        a, b = eval_at_origin(e.base), eval_at_origin(e.exponent)
        if a is None or b is None:
            return None
        return exact_pow(a, b)
    if isinstance(e, ir.Call):
        vals = [eval_at_origin(a) for a in e.args]
        if len(vals) != 1 or vals[0] is None:
            return None
        return exact_call(e.fn, vals[0])
    raise TypeError(e)
