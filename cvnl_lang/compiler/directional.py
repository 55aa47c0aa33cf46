"""Directional derivatives of neural functions inside a sum: sum_k t_k(x) * dF/dx_k (F applied once).

A Lie derivative grad V . f arrives as the sympy sum  t_1 * Derivative(V(x), x_1) + t_2 * ...
Both enclosure back ends (the torch verifier and the arb re-check) evaluate such a group as one
directional derivative pushed forward through the network, which is much tighter than enclosing
every partial derivative on its own and summing: the partials vary strongly and together, and their
separate remainders add up, while their combination along f varies little. This module only
recognises the pattern; each back end encloses it with its own arithmetic.
"""
from __future__ import annotations

import sympy as sp
from sympy.core.function import AppliedUndef


def _derivative_factor(term: sp.Expr):
    """(application, variable, coefficient) when ``term`` is coefficient * dF/dx with exactly one
    factor a first-order partial derivative of a function application F with distinct symbol
    arguments; else None."""
    if isinstance(term, sp.Derivative):
        factors = (term,)
    elif isinstance(term, sp.Mul):
        factors = term.args
    else:
        return None
    found = [i for i, f in enumerate(factors) if isinstance(f, sp.Derivative)]
    if len(found) != 1:
        return None
    d = factors[found[0]]
    app = d.expr
    if (not isinstance(app, AppliedUndef) or len(d.variable_count) != 1 or d.variable_count[0][1] != 1
            or not all(isinstance(a, sp.Symbol) for a in app.args) or len(set(app.args)) != len(app.args)):
        return None
    wrt = d.variable_count[0][0]
    if wrt not in app.args:
        return None
    rest = factors[:found[0]] + factors[found[0] + 1:]
    # (a coefficient may itself hold derivatives: the identity sum_k t_k dF/dx_k holds for any t)
    return app, wrt, sp.Mul(*rest) if rest else sp.Integer(1)


def split_directional(e: sp.Add) -> tuple[list[tuple[AppliedUndef, list[sp.Expr]]], list[sp.Expr]]:
    """Split a sum into directional-derivative groups and the other terms.

    Returns ``(groups, rest)``: each group is (F(x), [t_1, ..., t_n]) meaning sum_k t_k dF/dx_k, with
    t_k the summed coefficients of the k-th argument's derivative (0 where absent); only functions
    whose derivatives appear along two or more arguments form a group (one partial gains nothing).
    ``rest`` holds every other term. ``sum(groups) + sum(rest) == e`` exactly."""
    by_app: dict = {}
    order: list = []
    rest: list[sp.Expr] = []
    parsed = []
    for term in e.args:
        hit = _derivative_factor(term)
        parsed.append((term, hit))
        if hit is not None:
            app, wrt, _ = hit
            if app not in by_app:
                by_app[app] = set()
                order.append(app)
            by_app[app].add(wrt)
    grouped = {app for app in order if len(by_app[app]) >= 2}
    coefs: dict = {app: [sp.Integer(0)] * len(app.args) for app in grouped}
    for term, hit in parsed:
        if hit is not None and hit[0] in grouped:
            app, wrt, c = hit
            k = list(app.args).index(wrt)
            coefs[app][k] = coefs[app][k] + c
        else:
            rest.append(term)
    return [(app, coefs[app]) for app in order if app in grouped], rest
