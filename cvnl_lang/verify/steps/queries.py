"""Optimisation queries the pipeline asks the built-in verifier, built from candidates.

Every level the pipeline certifies comes from one certified ``sup`` over a closed region:

* largest level with a property: ``c* = inf{ V : x violates }`` = ``-sup(-V)`` over the closed
  violating region; any c strictly below the certified lower bound of that inf is proved, since
  every x with V(x) <= c then lies outside the violating region;
* smallest inner level of a reach band: ``c = sup{ V : V <= v, x violates }``; every x with
  ``c < V <= v`` satisfies the decrease strictly.

Sources x_j of couplings are relaxed to a box B_j that encloses V_j(v_j) (itself a certified sup
of +-x_jk). A coupling term affine in x_j then has a closed-form supremum over B_j,
``a(x_i) + sum_k (b_k(x_i) m_k + |b_k(x_i)| r_k)`` (m, r: centre and radius of B_j), which keeps
every reach query in the dimension of one subsystem. Relaxing to a superset only enlarges sups,
so it is sound; terms not affine in x_j keep x_j as variables of the search.
"""
from __future__ import annotations

from fractions import Fraction

import sympy as sp

from cvnl_lang.compiler.obligation import Obligation


def box_of(ir, sub_name: str, symbols) -> dict:
    sub = ir.subsystem(sub_name)
    return {sym: (Fraction(st.lo), Fraction(st.hi)) for sym, st in zip(symbols, sub.states)}


def _needs(*exprs) -> frozenset:
    names = set()
    for e in exprs:
        for f in e.atoms(sp.Function):
            names.add(type(f).__name__.lower())
    return frozenset(n for n in names if n in {"sin", "cos", "tan", "exp", "log", "sqrt", "tanh", "abs"})


def query(id_: str, kind: str, variables, box, region, goal, functions, origin=None, meta=None) -> Obligation:
    return Obligation(id=id_, kind=kind, variables=tuple(variables), box=dict(box), region=tuple(region),
                      goal=goal, bound=None, origin=origin, functions=dict(functions),
                      needs=_needs(goal, *[c.expr for c in region]) | (frozenset({"tanh"}) if functions else frozenset()),
                      meta=dict(meta or {}))


def lie_derivative(cand, field: sp.Matrix) -> sp.Expr:
    return sp.Add(*[g * fk for g, fk in zip(cand.grad, list(field))])


def relax_sources(expr: sp.Expr, source_boxes: dict[sp.Symbol, tuple[Fraction, Fraction]]):
    """sup over x_j in its box of ``expr``, as an expression in the remaining variables.

    Returns (relaxed_expr, leftover_symbols): leftover symbols are sources in which expr is not
    affine; they stay free (the caller keeps them as search variables with their box)."""
    src = [s for s in source_boxes if expr.has(s)]
    if not src:
        return expr, []
    affine = all(sp.diff(expr, a, b) == 0 for a in src for b in src)
    if not affine:
        return expr, src
    base = expr.subs({s: 0 for s in src})
    out = base
    for s in src:
        lo, hi = source_boxes[s]
        b = sp.diff(expr, s)
        mid = sp.Rational(lo + hi, 2)
        rad = sp.Rational(hi - lo, 2)
        out = out + b * mid + sp.Abs(b) * rad
    return out, []
