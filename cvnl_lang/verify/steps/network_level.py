"""The network certificate's level: a certified lower bound of V on the boundary of D.

On a face F of D_i (one of x_i's states at an end of its range, every other subsystem anywhere in
its own box), every term of V = Σ_k S_k + Σ_e U_e is non-negative (the pieces prove it), so

    V >= S_i(x_i) + Σ_{e = {i, j}} (U_e(x_i, x_j) + S_j(x_j))    (each neighbour j counted once)
      >= min_F S_i + Σ_j min_{F × D_j} (U_e + S_j).

The first term is the face query ``network.face.<i>.<state>.<side>``; each neighbour's is
``network.face.<i>.<state>.<side>.via.<j>``. A neighbour's term is what it costs to reach the face
while the line to j stretches or j follows: in a grid a machine weakly tied to the reference but
strongly to its neighbours gets almost all of its bound from them. The level is below the least
face bound. Neighbour queries are asked only where the face's own bound is below what the grid
estimates say the level can reach (elsewhere they could not move the least bound); the checker
counts whichever it finds, each term being >= 0 whether asked or not.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import sympy as sp

from cvnl_lang.compiler.passes import network_queries as NQ
from cvnl_lang.verify.contract import Answer

VIA_GRID = 1024          # grid points of a neighbour term's estimate (steers which queries are asked)
VIA_WORTH = 1e-3         # a neighbour term below this share of the estimated level is not asked for


def _rational(q: Fraction) -> sp.Rational:
    return sp.Rational(q.numerator, q.denominator)


def _state(v) -> str:
    return str(v).split(".", 1)[1]


@dataclass
class FaceBound:
    """One face's certified lower bound of V: its own storage's minimum plus its neighbours' terms."""
    node: str
    state: str
    side: str
    own: Fraction
    via: dict = field(default_factory=dict)     # neighbour -> certified min of U_e + S_j on the face

    @property
    def total(self) -> Fraction:
        return self.own + sum((max(Fraction(0), v) for v in self.via.values()), Fraction(0))


def neighbours(structure) -> dict:
    """subsystem -> [(neighbour, edge storage)], one entry per edge."""
    out = {n: [] for n in structure.nodes}
    for e in structure.edges:
        out[e.a].append((e.b, e.storage))
        out[e.b].append((e.a, e.storage))
    return out


def via_obligation(node: str, face_var, side: str, end: Fraction, other: str, U: sp.Expr, S_other: sp.Expr,
                   boxes: dict):
    """sup -(U_e + S_j) on the face (face_var = end) of D_node × D_other, in the variables the goal
    reads (sorted by name, as the checker rebuilds them)."""
    goal = sp.expand(-(U + S_other).subs(face_var, _rational(end)))
    variables = tuple(sorted(goal.free_symbols, key=str))
    if not variables:
        return None
    box = {**boxes[node], **boxes[other]}
    return NQ.query(f"network.face.{node}.{_state(face_var)}.{side}.via.{other}", NQ.KIND, variables,
                    {v: box[v] for v in variables}, [], goal, {},
                    meta={"subsystem": node, "face": [str(face_var), side], "via": other})


def _grid_min(expr: sp.Expr, variables, box) -> float:
    from .network import _grid, _values
    X = _grid(variables, box, VIA_GRID)
    return float(np.min(_values(expr, variables, X)))


def base_faces(structure, faces: dict, boxes: dict) -> list:
    obs = []
    for n, S in faces.items():
        obs += NQ.faces(f"network.face.{n}", tuple(structure.nodes[n].symbols), boxes[n], S, {"subsystem": n})
    return obs


def choose_via(structure, faces: dict, boxes: dict, own: list[FaceBound]) -> list:
    """The neighbour queries worth asking: on faces whose own bound is below the grid estimate of
    the least face bound with neighbours (a face above it cannot be the least one)."""
    nbrs = neighbours(structure)
    plans, estimates = [], []
    for fb in own:
        face_var = next(v for v in structure.nodes[fb.node].symbols if _state(v) == fb.state)
        end = boxes[fb.node][face_var][0 if fb.side == "lo" else 1]
        terms = []
        for other, U in nbrs[fb.node]:
            ob = via_obligation(fb.node, face_var, fb.side, end, other, U, faces[other], boxes)
            if ob is not None:
                terms.append((_grid_min(-ob.goal, ob.variables, ob.box), ob))
        plans.append((fb, terms))
        estimates.append(float(fb.own) + sum(max(0.0, t) for t, _ in terms))
    target = min(estimates) if estimates else 0.0
    chosen = []
    for fb, terms in plans:
        if float(fb.own) < target:
            chosen += [ob for est, ob in terms if est > VIA_WORTH * target]
    return chosen


def certified_level(ledger, structure, faces: dict, boxes: dict, failures: list) -> list[FaceBound] | None:
    """Every face's bound (own storage, then neighbours where they can matter); None after a
    failure (appended to ``failures``)."""
    obs = base_faces(structure, faces, boxes)
    own = []
    for ob, e in zip(obs, ledger.sup_many(obs)):
        if e.answer != Answer.BOUNDED:
            failures.append(f"{e.id}: {e.answer}")
            continue
        var, side = ob.meta["face"]
        own.append(FaceBound(ob.meta["subsystem"], _state(var), side, -Fraction(e.bound)))
    if failures:
        return None
    via = choose_via(structure, faces, boxes, own)
    index = {(fb.node, fb.state, fb.side): fb for fb in own}
    for ob, e in zip(via, ledger.sup_many(via)):
        if e.answer == Answer.BOUNDED:      # an unanswered neighbour term only leaves the bound lower
            var, side = ob.meta["face"]
            index[(ob.meta["subsystem"], _state(var), side)].via[ob.meta["via"]] = -Fraction(e.bound)
    return own
