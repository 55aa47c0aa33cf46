"""The table's elementary functions in arb ball arithmetic: value, derivative and monotonicity.

Both arb evaluators (``evaluate``'s scalar one and ``compiled``'s batched one) read their function
rules from ``RULES``: name -> Rule(phi, dphi, mono). phi(X) and dphi(X) are balls containing
phi(x) and phi'(x) for every x in the ball X, and NaN balls (which pass no test) where X leaves the
domain; ``mono``: phi is non-decreasing, so its range on X is the union of its values at X's ends.

Two functions have rules written out below (tanh: tighter than the generic rule; abs: not
differentiable at 0). Every other table function gets the generic rule from its row:
phi is the ``arb`` method, guarded by the row's domain; dphi is the row's derivative expression
in ball arithmetic (``ball``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import flint
import sympy as sp

from cvnl_lang import functions

arb = flint.arb
NAN = arb.nan()
ONE = arb(1)
UNIT = arb(0, 1)   # a ball containing [-1, 1]


def imul(X: arb, Y: arb) -> arb:
    """Interval (endpoint) product: tighter than the ball product, which adds r1 r2."""
    if not (X.is_finite() and Y.is_finite()):
        return NAN
    a, b, c, d = X.lower(), X.upper(), Y.lower(), Y.upper()
    out = a * c
    for p in (a * d, b * c, b * d):
        out = out.union(p)
    return out


def imono(X: arb, phi) -> arb:
    """phi(X) for non-decreasing phi, from the endpoints."""
    if not X.is_finite():
        return NAN
    return phi(X.lower()).union(phi(X.upper()))


def ipow(X: arb, n: int) -> arb:
    if not X.is_finite():
        return NAN
    if n % 2:
        return imono(X, lambda x: x ** n)
    lo = arb(0) if X.contains(0) else X.abs_lower()
    return (lo ** n).union(X.abs_upper() ** n)


def isech2(X: arb) -> arb:
    if not X.is_finite():
        return NAN
    lo = arb(0) if X.contains(0) else X.abs_lower()
    return (lo.sech() ** 2).union(X.abs_upper().sech() ** 2)


def sign(x: arb) -> arb:
    """A ball containing every slope of |.| on x."""
    if x > 0:
        return ONE
    if x < 0:
        return -ONE
    return UNIT


@dataclass(frozen=True)
class Rule:
    phi: Callable[[arb], arb]
    dphi: Callable[[arb], arb]
    mono: bool


# tanh: sech^2 from the ends of |x| (tighter than 1 - tanh^2 in balls); abs: not differentiable at 0
DEDICATED = {
    "tanh": Rule(arb.tanh, isech2, True),
    "abs": Rule(abs, sign, False),
}


def _in_domain(row: functions.Function, x: arb) -> bool:
    m = row.monotone
    if m is None or m.domain_lo is None:
        return True
    return bool(x > m.domain_lo) if m.strict else bool(x >= m.domain_lo)


def _generic_phi(row: functions.Function):
    method = getattr(arb, row.arb)

    def phi(x: arb) -> arb:
        return method(x) if _in_domain(row, x) else NAN
    return phi


def ball(e: sp.Expr, t: sp.Symbol) -> Callable[[arb], arb]:
    """A function X -> a ball containing e(x) for every x in the ball X, compiled once from e (an
    expression in t of numbers, +, *, integer and half powers and table functions); the ball is NaN
    where e may be undefined on X. Built once per function: the leaves call it, not the tree walk."""
    if e == t:
        return lambda X: X
    if isinstance(e, sp.Rational):
        c = arb(flint.fmpq(int(e.p), int(e.q)))
        return lambda X: c
    if isinstance(e, (sp.Add, sp.Mul)):
        parts = [ball(a, t) for a in e.args]
        if isinstance(e, sp.Add):
            def add(X):
                out = parts[0](X)
                for p in parts[1:]:
                    out = out + p(X)
                return out
            return add

        def mul(X):
            out = parts[0](X)
            for p in parts[1:]:
                out = imul(out, p(X))
            return out
        return mul
    if isinstance(e, sp.Pow) and isinstance(e.exp, sp.Rational) and int(e.exp.q) in (1, 2):
        base, p, half = ball(e.base, t), int(e.exp.p), int(e.exp.q) == 2

        def power(X):
            B = base(X)
            if not B.is_finite():
                return NAN
            if half:
                if not B >= 0:
                    return NAN
                B = B.sqrt()
            P = ipow(B, abs(p)) if abs(p) != 1 else B
            if p > 0:
                return P
            return 1 / P if not P.contains(0) else NAN
        return power
    name = functions.needs_name(type(e))
    if name is not None and len(e.args) == 1:
        arg = ball(e.args[0], t)

        def apply(X):
            r = RULES[name]
            A = arg(X)
            if not A.is_finite():
                return NAN
            return imono(A, r.phi) if r.mono else r.phi(A)
        return apply
    raise ValueError(f"no ball rule for {e}")


def _generic(row: functions.Function) -> Rule:
    t = sp.Symbol("t", real=True)
    derivative = ball(row.derivative(sp, t), t)

    def dphi(x: arb) -> arb:
        if not (x.is_finite() and _in_domain(row, x)):
            return NAN
        return derivative(x)
    return Rule(_generic_phi(row), dphi, row.monotone is not None)


RULES: dict[str, Rule] = {f.name: DEDICATED[f.name] if f.name in DEDICATED else _generic(f)
                          for f in functions.TABLE if f.sympy_class}
