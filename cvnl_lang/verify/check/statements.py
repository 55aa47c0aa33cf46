"""Does a serialised obligation state exactly what a step of the argument needs?

An expected statement is "sup/prove ``goal`` over {x in a box : lo_k <= e_k(x) <= hi_k}", where the
box must contain a set the checker has established (a subsystem's domain, an ellipsoid's or a
verified source box's projection). Expressions are compared exactly (sympy expansion of their
difference, with absolute values' arguments expanded too), and every neural function an
expression applies must carry exactly the candidate's weights.
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import sympy as sp

from .model import Candidate, same_network


def canonical(e: sp.Expr) -> sp.Expr:
    e = sp.expand(e)
    if e.has(sp.Abs):
        e = sp.expand(e.replace(sp.Abs, lambda a: sp.Abs(sp.expand(a))))
    return e


def same_expr(a: sp.Expr, b: sp.Expr) -> bool:
    if a == b:
        return True
    return canonical(a - b) == 0 or canonical(a) == canonical(b)


@dataclass(frozen=True)
class Projection:
    """What is known of a set's extent along one variable: [lo, hi], or |x| <= sqrt(r2) (r2 exact)."""
    lo: Fraction | None = None
    hi: Fraction | None = None
    radius_sq: Fraction | None = None


def covers(interval, domain, proj: Projection | None) -> bool:
    """Does ``interval`` contain every point of ``domain`` that the projection allows?"""
    blo, bhi = Fraction(interval[0]), Fraction(interval[1])
    dlo, dhi = domain
    if proj is None:
        return blo <= dlo and dhi <= bhi
    if proj.radius_sq is not None:   # the set lies in [max(dlo, -r), min(dhi, r)]
        def reaches(b, end):
            return b >= end or (b >= 0 and b * b >= proj.radius_sq)
        return reaches(bhi, dhi) and reaches(-blo, -dlo)
    lo = dlo if proj.lo is None else max(dlo, proj.lo)
    hi = dhi if proj.hi is None else min(dhi, proj.hi)
    return lo > hi or (blo <= lo and hi <= bhi)


def mismatch(ob, *, variables, domain: dict, projections: dict | None, region: list, goal=None,
             bound=None, candidates: list[Candidate] = ()) -> str | None:
    """None when ``ob`` states the expected claim; otherwise why not.

    region: [(expr, lo, hi)] in order; goal: the expected goal (None: not compared); bound: the
    expected proof bound (None: a query, whose bound must be absent)."""
    projections = projections or {}
    if set(ob.variables) != set(variables) or len(ob.variables) != len(variables):
        return f"variables {[str(v) for v in ob.variables]} are not {[str(v) for v in variables]}"
    for v in variables:
        if v not in ob.box or not covers(ob.box[v], domain[v], projections.get(v)):
            return f"the box of {v} does not contain the set the step needs"
    if len(ob.region) != len(region):
        return f"{len(ob.region)} region constraints, expected {len(region)}"
    for k, (c, (e, lo, hi)) in enumerate(zip(ob.region, region)):
        if (c.lo is None) != (lo is None) or (c.hi is None) != (hi is None):
            return f"region constraint {k} has other sides"
        if (lo is not None and Fraction(c.lo) != Fraction(lo)) or (hi is not None and Fraction(c.hi) != Fraction(hi)):
            return f"region constraint {k} has other limits"
        if not same_expr(c.expr, e):
            return f"region constraint {k} is another expression"
    if goal is not None and not same_expr(ob.goal, goal):
        return "the goal is another expression"
    if bound is None:
        if ob.bound is not None:
            return "a query must not carry a bound"
    elif ob.bound is None or Fraction(ob.bound) != Fraction(bound):
        return f"the bound is not {bound}"
    for cand in candidates:
        for name, nf in cand.functions.items():
            if name not in ob.functions or not same_network(ob.functions[name], nf):
                return f"the network {name} is not the candidate's"
    return None
