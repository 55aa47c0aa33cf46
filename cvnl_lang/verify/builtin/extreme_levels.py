"""Extreme-level queries built on ``sup`` (best-first branch and bound, no bisection).

* ``inf_level_violating``: certified bounds lower <= c* <= upper of
  c* = inf { V(x) : x in box, V(x) >= c1, lie(x) >= -eps }, computed as -sup(-V) over that region.
  For every c2 < c* (so for every c2 < lower), each x in the box with c1 <= V(x) <= c2 has
  lie(x) < -eps: the band obligation "c1 <= V <= c2 => lie <= -eps" holds. ``upper`` comes from a
  witness x (V(x) <= upper, lie(x) >= -eps confirmed), so no level above ``upper`` can pass the band
  with a strict margin. ``empty``: no violating point at all (every level up to the box's passes).
* ``min_value``: certified bounds of min V over the box (and region); the sublevel set {V <= c}
  is non-empty when ``upper < c`` (``witness`` is a point with V(witness) <= upper, by outward-rounded
  evaluation) and empty when ``lower > c``.
* ``min_on_box_boundary``: certified bounds of min V over the boundary of the box (the union of
  its 2n faces, each a sup query of -V); a sublevel set {V <= c} with c < min stays inside the box.
All return a LevelResult with ``lower`` (certified), ``upper`` (attained at a witness, when found).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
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
    witness: dict | None = None  # a point attaining ``upper`` (min_value, inf_level_violating)


def _frac(x) -> Fraction:
    return x if isinstance(x, Fraction) else Fraction(x)


def inf_level_violating(V: sp.Expr, lie: sp.Expr, variables, box, functions, c1, eps, tol: float = 1e-3,
                        options: VerifierOptions | None = None, ob_id: str = "level") -> LevelResult:
    ob = Obligation(id=ob_id, kind="neural_roa", variables=tuple(variables), box=dict(box),
                    region=(Constraint(V, lo=_frac(c1)), Constraint(lie, lo=-_frac(eps))),
                    goal=-V, bound=None, functions=dict(functions))
    r = sup(ob, tol, options)
    return LevelResult(lower=-r.upper, upper=-r.lower, empty=r.empty, results=[r], witness=r.witness)


def min_value(V: sp.Expr, variables, box, functions, tol: float = 1e-3, region=(),
              options: VerifierOptions | None = None, ob_id: str = "min") -> LevelResult:
    ob = Obligation(id=ob_id, kind="nonempty", variables=tuple(variables), box=dict(box), region=tuple(region),
                    goal=-V, bound=None, functions=dict(functions))
    r = sup(ob, tol, options)
    return LevelResult(lower=-r.upper, upper=-r.lower, empty=r.empty, results=[r], witness=r.witness)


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


__all__ = ["LevelResult", "inf_level_violating", "min_on_box_boundary", "min_value", "box_faces"]
