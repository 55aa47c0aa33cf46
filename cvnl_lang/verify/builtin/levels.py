"""Extreme-level queries built on ``sup`` (best-first branch and bound, no bisection).

* ``inf_level_violating``: a certified lower bound L of
  c* = inf { V(x) : x in box, V(x) >= c1, lie(x) >= -eps }, i.e. for every level c2 < L ... more
  precisely every x in the box with c1 <= V(x) <= c2 and c2 < c* satisfies lie(x) < -eps; at
  c2 = L the band obligation "c1 <= V <= L  =>  lie <= -eps" holds except possibly on the set
  {lie = -eps exactly} at V = L, so callers should prove it at a level slightly below L.
  Computed as -sup(-V) over the region {V >= c1, lie >= -eps}.
* ``min_on_box_boundary``: certified bounds of min V over the boundary of the box (the union of
  its 2n faces, each a sup query of -V); a sublevel set {V <= c} with c < min stays inside the box.
Both return a LevelResult with ``lower`` (certified), ``upper`` (attained at a witness, when found).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from fractions import Fraction

import sympy as sp

from cvnl_lang.compiler.obligation import Constraint, Obligation

from .search import VerifierOptions, sup


@dataclass
class LevelResult:
    lower: float                 # certified: the infimum is >= lower
    upper: float                 # the infimum is <= upper (from a feasible witness), inf if none
    empty: bool                  # the constraint set is empty: every level works
    results: list                # the underlying SupResults (certificates inside)


def _frac(x) -> Fraction:
    return x if isinstance(x, Fraction) else Fraction(x)


def inf_level_violating(V: sp.Expr, lie: sp.Expr, variables, box, functions, c1, eps, tol: float = 1e-3,
                        options: VerifierOptions | None = None, ob_id: str = "level") -> LevelResult:
    ob = Obligation(id=ob_id, kind="neural_roa", variables=tuple(variables), box=dict(box),
                    region=(Constraint(V, lo=_frac(c1)), Constraint(lie, lo=-_frac(eps))),
                    goal=-V, bound=None, functions=dict(functions))
    r = sup(ob, tol, options)
    return LevelResult(lower=-r.upper, upper=-r.lower, empty=r.empty, results=[r])


def box_faces(ob_box: dict, variables):
    for v in variables:
        lo, hi = ob_box[v]
        for side in (lo, hi):
            face = dict(ob_box)
            face[v] = (Fraction(side), Fraction(side))
            yield v, side, face


def min_on_box_boundary(V: sp.Expr, variables, box, functions, tol: float = 1e-3,
                        options: VerifierOptions | None = None, ob_id: str = "boundary") -> LevelResult:
    results = []
    lower, upper = math.inf, math.inf
    for v, side, face in box_faces(box, variables):
        ob = Obligation(id=f"{ob_id}.{v}={side}", kind="box", variables=tuple(variables), box=face,
                        region=(), goal=-V, bound=None, functions=dict(functions))
        r = sup(ob, tol, options)
        results.append(r)
        lower = min(lower, -r.upper)
        upper = min(upper, -r.lower)
    return LevelResult(lower=lower, upper=upper, empty=False, results=results)


__all__ = ["LevelResult", "inf_level_violating", "min_on_box_boundary", "box_faces", "replace"]
