"""The local inequalities of the network certificate (``energy.py``), built here and nowhere else.

Each storage and each piece of the decrease vanishes at the origin with its gradient, so "h <= 0
on a box around 0" is tight there and no branch and bound closes the boxes that touch 0. It is
proved in two parts (``tight``):

* **near the origin** (the box R = prod [-r_k, r_k]): the scaled Hessian D H(y) D has every
  Gershgorin row d_k² H_kk + Σ_{l≠k} |d_k d_l H_kl| <= -τ at every y in R, so H(y) is negative
  definite there, and h(y) = ∫_0^1 (1 - t) y'H(ty)y dt < 0 for y ≠ 0 (h(0) = 0, ∇h(0) = 0 exactly;
  the ellipsoid {Σ (y_k / r_k)² <= 1} lies in the convex R);
* **away from it** (the box outside that ellipsoid): h <= -τ.

With τ = 0 the conclusion is h <= 0 (no strictness). The level comes from queries of -S_i on
every face of the subsystem's box (``faces``).
"""
from __future__ import annotations

from fractions import Fraction

import sympy as sp

from cvnl_lang.compiler.obligation import Constraint, Obligation
from cvnl_lang.compiler.passes.queries import query

KIND = "network"


def _prove(ob: Obligation, bound: Fraction) -> Obligation:
    return ob.with_bound(Fraction(bound))


def ellipsoid(variables, radii: dict) -> sp.Expr:
    return sp.Add(*[(v / sp.Rational(radii[v].numerator, radii[v].denominator)) ** 2 for v in variables])


def gershgorin_rows(h: sp.Expr, variables, scale: dict) -> list[sp.Expr]:
    """Row k of D H D's Gershgorin bound: d_k² H_kk + Σ_{l≠k} |d_k d_l H_kl| (D = diag(scale))."""
    H = sp.hessian(h, variables)
    d = [sp.Rational(scale[v].numerator, scale[v].denominator) for v in variables]
    rows = []
    for k in range(len(variables)):
        row = d[k] ** 2 * H[k, k]
        for l in range(len(variables)):
            if l != k:
                off = sp.expand(d[k] * d[l] * H[k, l])
                if off != 0:
                    row += sp.Abs(off)
        rows.append(sp.expand(row))
    return rows


def tight(id_: str, variables, box: dict, h: sp.Expr, radii: dict, scale: dict, tau: Fraction,
          meta: dict, rows: list | None = None) -> list[Obligation]:
    """The proofs of "h < 0 on box away from 0" (τ > 0) or "h <= 0" (τ = 0) described above:
    ``<id>.band`` and ``<id>.row<k>``; ``rows``: ``gershgorin_rows(h, variables, scale)`` when the
    caller has them already."""
    variables = tuple(variables)
    rows = rows if rows is not None else gershgorin_rows(h, variables, scale)
    band = query(f"{id_}.band", KIND, variables, box, [Constraint(ellipsoid(variables, radii), Fraction(1), None)],
                 h, {}, meta={**meta, "part": "band"})
    inner = {v: (-radii[v], radii[v]) for v in variables}
    rows = [_prove(query(f"{id_}.row{k}", KIND, variables, inner, [], row, {}, meta={**meta, "part": f"row{k}"}),
                   -tau) for k, row in enumerate(rows)]
    return [_prove(band, -tau)] + rows


def faces(id_: str, variables, box: dict, S: sp.Expr, meta: dict) -> list[Obligation]:
    """``sup -S`` on each face of the box (the face's variable fixed at its end, exactly):
    ``<id>.<state>.lo`` / ``.hi``. Their negations bound S from below on the box's boundary."""
    out = []
    for v in variables:
        for side, end in (("lo", box[v][0]), ("hi", box[v][1])):
            rest = tuple(u for u in variables if u != v)
            goal = sp.expand(-S.subs(v, sp.Rational(end.numerator, end.denominator)))
            out.append(query(f"{id_}.{str(v).split('.')[-1]}.{side}", KIND, rest, {u: box[u] for u in rest}, [],
                             goal, {}, meta={**meta, "face": [str(v), side]}))
    return out
