"""IR expressions -> sympy, built node by node (never sympify of user text).

Every state becomes a real sympy Symbol named ``<subsystem>.<state>`` (e.g. ``S3.x1``), so
sympy results print in source names. Numbers become exact Rationals from the decimal text.
"""
from __future__ import annotations

from functools import lru_cache

import sympy as sp

from cvnl_lang import functions
from cvnl_lang.compiler.ir import Bin, Call, Expr, Neg, Num, Pow, SubsystemIR, Var

_FUNCS = functions.sympy_functions()


@lru_cache(maxsize=None)
def state_symbol(subsystem: str, state: str) -> sp.Symbol:
    return sp.Symbol(f"{subsystem}.{state}", real=True)


def to_sympy(e: Expr) -> sp.Expr:
    if isinstance(e, Num):
        f = e.value
        return sp.Rational(f.numerator, f.denominator)
    if isinstance(e, Var):
        return state_symbol(e.subsystem, e.state)
    if isinstance(e, Neg):
        return -to_sympy(e.arg)
    if isinstance(e, Bin):
        a, b = to_sympy(e.left), to_sympy(e.right)
        if e.op == "+":
            return a + b
        if e.op == "-":
            return a - b
        if e.op == "*":
            return a * b
        if e.op == "/":
            return a / b
        raise ValueError(f"unknown operator {e.op!r}")
    if isinstance(e, Pow):
        return to_sympy(e.base) ** to_sympy(e.exponent)
    if isinstance(e, Call):
        return _FUNCS[e.fn](*(to_sympy(a) for a in e.args))
    raise TypeError(f"not an IR expression: {e!r}")


def subsystem_symbols(sub: SubsystemIR) -> list[sp.Symbol]:
    return [state_symbol(sub.name, s) for s in sub.state_names]


def subsystem_field(sub: SubsystemIR) -> sp.Matrix:
    """f_i as a column vector in the order of the declared states."""
    return sp.Matrix([to_sympy(sub.equations[s]) for s in sub.state_names])
