"""The optimisation queries the verification steps decide, built here and nowhere else.

Each is the query form (``bound=None``: "sup goal over the region") of one of the paper's
inequalities, or a narrowing of one by a named transformation of ``relax.py``. The steps in
``cvnl_lang/verify/steps`` only choose levels and read answers. Every level they certify comes
from one certified ``sup`` over a closed region:

* largest level with a property: ``c* = inf{ V : x violates }`` = ``-sup(-V)`` over the closed
  violating region; any c strictly below the certified lower bound of that inf is proved, since
  every x with V(x) <= c then lies outside the violating region (``level``);
* smallest inner level of a reach band: ``c = sup{ V : V <= v, x violates }``; every x with
  ``c < V <= v`` satisfies the decrease strictly (``reach_violation``, then ``band_statement``);
* Step 1's constants as sups of the remainder and coupling norms (``local_sups``, ``pair_sups``);
* a source's extent along a state, for the boxes its neighbours' queries relax it to
  (``source_extent``).
"""
from __future__ import annotations

from dataclasses import replace
from fractions import Fraction

import sympy as sp

from cvnl_lang.compiler.obligation import Constraint, Obligation
from cvnl_lang.compiler.passes import obligations as O
from cvnl_lang.compiler.passes.relax import restrict_box, sources_to_boxes, split_separable
from cvnl_lang.compiler.passes.obligations import coupling_frobenius_goal, local_frobenius_goal
from cvnl_lang.compiler.passes.weighted_norms import coupling_goals, remainder_goal
from cvnl_lang.compiler.rational import sqrt_upper, to_fraction


def box_of(ir, sub_name: str, symbols) -> dict:
    sub = ir.subsystem(sub_name)
    return {sym: (Fraction(st.lo), Fraction(st.hi)) for sym, st in zip(symbols, sub.states)}


def subsystem_span(ir, name):
    try:
        return ir.subsystem(name).span
    except KeyError:
        return None


def coupling_span(ir, target, source):
    for c in ir.couplings:
        if c.target == target and c.source == source:
            return c.span
    return None


def query(id_: str, kind: str, variables, box, region, goal, functions, origin=None, meta=None) -> Obligation:
    """A query ``sup goal over region ∩ box``; ``needs`` lists the functions it applies."""
    region = tuple(region)
    return Obligation(id=id_, kind=kind, variables=tuple(variables), box=dict(box), region=region, goal=goal,
                      bound=None, origin=origin, functions=dict(functions),
                      needs=O.needs_of([goal] + [c.expr for c in region], functions), meta=dict(meta or {}))


def coupling_terms(der, cand, target: str) -> list[tuple[str, sp.Expr]]:
    """[(source, ∇V_i · G_ij)] for every source of ``target``, in the derivation's coupling order."""
    return [(s, cand.lie_derivative(cd.G)) for (t, s), cd in der.couplings.items() if t == target]


# ---------------------------------------------------------------- Step 0: isolated levels
def level(ir, cand, violating, tag: str, kind: str, meta: dict | None = None) -> Obligation:
    """``sup -V`` over the violating region in the subsystem's box: its negation bounds from below
    the smallest V at which the property fails.  id ``level.<tag>.<S>``."""
    syms = tuple(cand.symbols)
    n = cand.subsystem
    return query(f"level.{tag}.{n}", kind, syms, box_of(ir, n, syms), violating, -cand.V, cand.functions,
                 subsystem_span(ir, n), meta if meta is not None else {"subsystem": n, "tag": tag})


def local_violation(sd, threshold: Fraction) -> list[Constraint]:
    """Where the isolated local condition 2||P Dg||_F <= λmin(Q) - margin fails (threshold: half of
    the right-hand side): ||P Dg||_F^2 >= threshold^2."""
    return [Constraint(local_frobenius_goal(sd), threshold * threshold, None)]


def outside(V: sp.Expr, level_: Fraction) -> list[Constraint]:
    """Where an inclusion {W <= c} ⊂ {V <= level} can fail: V >= level."""
    return [Constraint(V, level_, None)]


def decrease_violation(cand, field: sp.Matrix, inner: Fraction, eps: Fraction) -> list[Constraint]:
    """Where the band condition V >= inner ⇒ ∇V·f <= -eps fails."""
    return [Constraint(cand.V, inner, None), Constraint(cand.lie_derivative(field), -eps, None)]


def face_minimum(ir, cand, state, side: str, face_box: dict) -> Obligation:
    """``sup -V`` on one face of the box (its negation: min V there).  id ``boxcap.<kind>.<S>.<x>_<side>``."""
    n = cand.subsystem
    return query(f"boxcap.{cand.kind}.{n}.{state.name.split('.')[-1]}_{side}", "box", tuple(cand.symbols), face_box,
                 (), -cand.V, cand.functions, subsystem_span(ir, n), {"subsystem": n})


def value_at_origin(ir, cand, kind: str) -> Obligation:
    """V on the point box {0}.  id ``nonempty.<kind>.<S>``."""
    n = cand.subsystem
    point = {s: (Fraction(0), Fraction(0)) for s in cand.symbols}
    return query(f"nonempty.{kind}.{n}", "nonempty", tuple(cand.symbols), point, (), cand.V, cand.functions,
                 subsystem_span(ir, n), {"subsystem": n})


# ---------------------------------------------------------------- Step 1: network local stability
def ellipsoid_box(P: sp.Matrix, syms, level_: Fraction, full: dict) -> dict:
    """Exact enclosure of {xᵀPx <= level}: |x_k| <= sqrt(level (P^-1)_kk), rounded up rationally."""
    Pinv = P.inv()
    out = {}
    for k, s in enumerate(syms):
        half = sqrt_upper(level_ * to_fraction(Pinv[k, k]))
        out[s] = (max(full[s][0], -half), min(full[s][1], half))
    return out


def sublevel_box(ir, der, name: str, level_: Fraction) -> dict:
    """Root box of a query over {xᵀP x <= level} ∩ box: the ellipsoid's exact bounding box."""
    d = der.subsystems[name]
    return ellipsoid_box(d.P, d.symbols, level_, box_of(ir, name, d.symbols))


def local_sups(ir, der, form: str, c: dict[str, Fraction]) -> list[Obligation]:
    """One query per subsystem, the sup of Step 1's remainder norm over {V_S <= c_S}: the paper's
    ||P Dg||_F^2 (``local.<S>``) or the weighted ||P^(1/2) Dg P^(-1/2)||_F^2 (``local_w.<S>``)."""
    out = []
    for s in ir.subsystems:
        n = s.name
        ob = O.local(ir, der, n, c[n]) if form == "paper" else O.local_weighted(ir, der, n, c[n])
        ob = restrict_box(ob, sublevel_box(ir, der, n, c[n]))
        out.append(_with_meta(ob, {"subsystem": n, "level": c[n]}, subsystem_span(ir, n)))
    return out


def pair_sups(ir, der, form: str, c: dict[str, Fraction]) -> list[tuple[tuple, Obligation]]:
    """[(slot, query)]: queries whose sups add up, per slot, to a bound of a coupling's Step 1
    norm over {V_t <= c_t} x {V_s <= c_s}. slot = (t, s) for the paper's ||P DG||_F^2, ((t, s), which)
    with which in (own, other) for the weighted form. A goal that separates becomes a target and a
    source query (ids ``<id>.target`` / ``<id>.source``), else one query over both sets."""
    out = []
    for (t, s) in der.couplings:
        if form == "paper":
            pieces = [((t, s), O.local_gain(ir, der, t, s, c[t], c[s]))]
        else:
            pieces = [(((t, s), which), O.local_weighted_gain(ir, der, t, s, which, c[t], c[s]))
                      for which in ("own", "other")]
        for slot, ob in pieces:
            ob = _with_meta(ob, {"target": t, "source": s, "levels": [c[t], c[s]]}, coupling_span(ir, t, s))
            split = split_separable(ob, [("target", tuple(der.subsystems[t].symbols)),
                                         ("source", tuple(der.subsystems[s].symbols))])
            box = {**sublevel_box(ir, der, t, c[t]), **sublevel_box(ir, der, s, c[s])}
            out += [(slot, restrict_box(q, box)) for q in (split if split is not None else [ob])]
    return out


# ---------------------------------------------------------------- Steps 2-3: reach chains
def source_extent(ir, cand, state, sign: int, level_: Fraction) -> Obligation:
    """``sup ±x_k`` over {V <= level} ∩ box: one side of the box enclosing a source's set.
    id ``srcbox.<kind>.<S>.<x><+|->``."""
    n = cand.subsystem
    syms = tuple(cand.symbols)
    return query(f"srcbox.{cand.kind}.{n}.{state.name.split('.')[-1]}{'+' if sign > 0 else '-'}", "box", syms,
                 box_of(ir, n, syms), [Constraint(cand.V, None, level_)], sign * state, cand.functions,
                 subsystem_span(ir, n), {"subsystem": n, "level": level_})


def reach_violation(ir, der, cand_i, cands_j: dict, v_i: Fraction, v_j: dict, eps: Fraction) -> Obligation:
    """Query form of ineq3: ``sup V_i`` over {V_i <= v_i, ∇V_i·(f_i + Σ_j G_ij) >= -eps} with every
    source x_j in {V_j <= v_j} (∩ boxes).  id ``reach_direct.<S>``."""
    n = cand_i.subsystem
    terms = coupling_terms(der, cand_i, n)
    total = cand_i.lie_derivative(der.subsystems[n].f)
    for _s, term in terms:
        total = total + term
    sources = [s for s, _ in terms]
    region = [Constraint(cand_i.V, None, v_i), Constraint(total, -eps, None)]
    region += [Constraint(cands_j[s].V, None, v_j[s]) for s in sources]
    variables = list(cand_i.symbols) + [x for s in sources for x in cands_j[s].symbols]
    box = {**box_of(ir, n, cand_i.symbols)}
    for s in sources:
        box.update(box_of(ir, s, cands_j[s].symbols))
    functions = dict(cand_i.functions)
    for s in sources:
        functions.update(cands_j[s].functions)
    return query(f"reach_direct.{n}", "reach_direct", variables, box, region, cand_i.V, functions,
                 subsystem_span(ir, n), {"subsystem": n, "outer": v_i})


def reach_violation_in_boxes(ir, der, cand_i, cands_j: dict, v: dict, eps: Fraction, boxes: dict, kind: str,
                             range_of=None):
    """``reach_violation`` with the sources relaxed to their certified boxes and the root box
    narrowed to the target's: the query a reach iteration decides (one subsystem's dimension
    wherever the couplings are affine in the sources or, given ``range_of``, separate into target
    parts times source features: relax.sup_over_features)."""
    n = cand_i.subsystem
    ob = reach_violation(ir, der, cand_i, cands_j, v[n], v, eps)
    sources = [s for (t, s) in der.couplings if t == n]
    ob = sources_to_boxes(ob, {s: boxes[s] for s in sources}, meta={"subsystem": n, "outer": v[n], "kind": kind},
                          range_of=range_of)
    return restrict_box(ob, boxes[n])


def gain_in_boxes(ir, der, cand_i, cand_j, v_i: Fraction, v_j: Fraction, boxes: dict,
                  range_of=None) -> Obligation | None:
    """Query form of ineq4, ``sup ∇V_i·G_ij`` over {V_i <= v_i} with x_j relaxed to its box;
    None when the relaxation keeps x_j (the gain is then not reported).  id ``gain.<T>.<S>``."""
    i, j = cand_i.subsystem, cand_j.subsystem
    ob = O.gain(ir, der, cand_i, cand_j, v_i, v_j)
    ob = sources_to_boxes(ob, {j: boxes[j]}, meta={"target": i, "source": j, "levels": [v_i, v_j]},
                          range_of=range_of)
    if any(x in ob.variables for x in cand_j.symbols):
        return None
    ob = restrict_box(ob, boxes[i])
    return _with_meta(ob, ob.meta, coupling_span(ir, i, j))


def _with_meta(ob: Obligation, meta: dict, origin) -> Obligation:
    return replace(ob, meta=dict(meta), origin=origin)


__all__ = ["box_of", "coupling_frobenius_goal", "coupling_goals", "coupling_terms", "decrease_violation",
           "ellipsoid_box", "face_minimum", "gain_in_boxes", "level", "local_frobenius_goal",
           "local_sups", "local_violation", "outside", "pair_sups", "query", "reach_violation", "reach_violation_in_boxes",
           "remainder_goal", "source_extent", "sublevel_box", "value_at_origin"]
