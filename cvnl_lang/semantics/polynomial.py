"""Exact expansion of an IR expression into a polynomial {exponents: Fraction} (no sympy)."""
from __future__ import annotations

from fractions import Fraction

from cvnl_lang.compiler import ir
from cvnl_lang.semantics.values import literal_value

MAX_DEGREE = 64
MAX_TERMS = 20_000

Poly = dict[tuple[int, ...], Fraction]


class NotPolynomial(Exception):
    pass


def _mul(a: Poly, b: Poly) -> Poly:
    out: Poly = {}
    for ea, ca in a.items():
        for eb, cb in b.items():
            e = tuple(x + y for x, y in zip(ea, eb))
            if sum(e) > MAX_DEGREE:
                raise NotPolynomial("degree too high")
            out[e] = out.get(e, Fraction(0)) + ca * cb
    if len(out) > MAX_TERMS:
        raise NotPolynomial("too many terms")
    return {e: c for e, c in out.items() if c != 0}


def _add(a: Poly, b: Poly, sign: int = 1) -> Poly:
    out = dict(a)
    for e, c in b.items():
        out[e] = out.get(e, Fraction(0)) + sign * c
    return {e: c for e, c in out.items() if c != 0}


def expand(e: ir.Expr, variables: list[ir.Var]) -> Poly:
    n = len(variables)
    zero = tuple(0 for _ in range(n))

    def const(q: Fraction) -> Poly:
        return {zero: q} if q != 0 else {}

    def go(x: ir.Expr) -> Poly:
        if isinstance(x, ir.Num):
            v = literal_value(x.text)
            if v is None:
                raise NotPolynomial(f"number {x.text} is out of range")
            return const(v)
        if isinstance(x, ir.Var):
            if x not in variables:
                raise NotPolynomial(f"it mentions {x.subsystem}.{x.state}")
            k = variables.index(x)
            return {tuple(1 if i == k else 0 for i in range(n)): Fraction(1)}
        if isinstance(x, ir.Neg):
            return {e2: -c for e2, c in go(x.arg).items()}
        if isinstance(x, ir.Bin):
            a, b = go(x.left), go(x.right)
            if x.op == "+":
                return _add(a, b)
            if x.op == "-":
                return _add(a, b, -1)
            if x.op == "*":
                return _mul(a, b)
            if set(b) - {zero} or not b:
                raise NotPolynomial("it divides by a non-constant" if b else "it divides by zero")
            return {e2: c / b[zero] for e2, c in a.items()}
        if isinstance(x, ir.Pow):
            p = go(x.exponent)
            if set(p) - {zero}:
                raise NotPolynomial("an exponent is not a constant")
            k = p.get(zero, Fraction(0))
            if k.denominator != 1 or k < 0 or k > MAX_DEGREE:
                raise NotPolynomial("exponents must be integers 0..64")
            out, base = const(Fraction(1)), go(x.base)
            for _ in range(int(k)):
                out = _mul(out, base)
            return out
        if isinstance(x, ir.Call):
            raise NotPolynomial(f"it uses {x.fn}()")
        raise NotPolynomial("unsupported expression")

    return go(e)
