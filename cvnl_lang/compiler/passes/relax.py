"""Named transformations of obligations: each returns a new obligation whose answer implies the
original's, so the verifier may decide the transformed statement in its place.

* ``sources_to_boxes``: the constraints V_j <= v_j of a coupling's source subsystems are replaced
  by boxes B_j enclosing those sets (certified by the caller), and every part of the region or goal
  affine in x_j is replaced by its closed-form supremum over B_j,
  ``a(x_i) + sum_k (b_k(x_i) m_k + |b_k(x_i)| r_k)`` (m, r: centre and radius of B_j). Relaxing to
  a superset only enlarges sups and violating regions, so a bound of the new query bounds the old;
  parts not affine in x_j that separate into target parts times source features phi_k(x_j)
  (``sup_over_features``, given the features' ranges over B_j) are bounded the same way with the
  ranges in place of the box; other parts keep x_j as a search variable bounded by B_j.
* ``restrict_box``: the root box narrowed to a box that encloses the region (an equivalent
  statement when the caller's box is a certified enclosure, e.g. an ellipsoid's exact bounding box).
* ``split_separable``: sup(f(x) + g(y)) over a product set X x Y is sup f + sup g, so a goal that
  separates by subsystem becomes one query per subsystem (each of that subsystem's dimension).
* ``band_statement``: the violation query ``sup V over {V <= v, F >= -eps}`` turned into the plain
  band statement ``c <= V <= v  =>  F <= -eps`` that a bound c above the sup makes true.
"""
from __future__ import annotations

from dataclasses import replace
from fractions import Fraction

import sympy as sp

from cvnl_lang.compiler.obligation import Constraint, Obligation
from cvnl_lang.compiler.passes.obligations import needs_of


def separate(expr: sp.Expr, src: set) -> dict | None:
    """``expr`` as sum_k a_k(x_i) phi_k(x_j): {phi_k: a_k} with each a_k free of the source
    symbols ``src`` and each phi_k reading only them (phi = 1 for the part that reads no source),
    after expanding products and trigonometric sums (sin(t_j - t_i) = sin t_j cos t_i - cos t_j
    sin t_i); None when some term mixes target and source states in one factor (tanh(x_j - x_i))."""
    parts: dict = {}
    for term in sp.Add.make_args(sp.expand(sp.expand_trig(expr))):
        source_factors, rest = [], []
        for factor in sp.Mul.make_args(term):
            free = factor.free_symbols
            if free & src:
                if free - src:
                    return None
                source_factors.append(factor)
            else:
                rest.append(factor)
        phi = sp.Mul(*source_factors)
        parts[phi] = parts.get(phi, sp.Integer(0)) + sp.Mul(*rest)
    return parts


def sup_over_features(expr: sp.Expr, source_box: dict, range_of) -> sp.Expr | None:
    """sup over x_j in its box of ``expr`` = a_0 + sum_k a_k phi_k(x_j) (``separate``) when each
    feature's range [l_k, h_k] over the box is known: a_0 + sum_k (a_k (l_k + h_k)/2 + |a_k| (h_k -
    l_k)/2), a function of the target's states alone (an upper bound: the features move in the box
    of their ranges, a superset of the values they take together). ``range_of(phi, box)``: exact
    (lo, hi) of phi over the box, or None. None when the expression does not separate."""
    parts = separate(expr, set(source_box))
    if parts is None:
        return None
    out = parts.pop(sp.Integer(1), sp.Integer(0))
    for phi, a in parts.items():
        bounds = range_of(phi, {s: source_box[s] for s in phi.free_symbols})
        if bounds is None:
            return None
        lo, hi = bounds
        out = out + a * sp.Rational(lo + hi, 2) + sp.Abs(a) * sp.Rational(hi - lo, 2)
    return out


def sup_over_box(expr: sp.Expr, source_box: dict[sp.Symbol, tuple[Fraction, Fraction]], range_of=None):
    """sup over x_j in its box of ``expr``, as an expression in the remaining variables.

    Returns (relaxed_expr, leftover_symbols): leftover symbols are sources in which expr is not
    affine and (with ``range_of``, see ``sup_over_features``) does not separate into target parts
    times source features; they stay free (the caller keeps them as search variables with their box)."""
    src = [s for s in source_box if expr.has(s)]
    if not src:
        return expr, []
    affine = all(sp.diff(expr, a, b) == 0 for a in src for b in src)
    if not affine:
        relaxed = sup_over_features(expr, source_box, range_of) if range_of is not None else None
        return (relaxed, []) if relaxed is not None else (expr, src)
    out = expr.subs({s: 0 for s in src})
    for s in src:
        lo, hi = source_box[s]
        slope = sp.diff(expr, s)
        out = out + slope * sp.Rational(lo + hi, 2) + sp.Abs(slope) * sp.Rational(hi - lo, 2)
    return out, []


def sup_over_sources(expr: sp.Expr, source_boxes: dict[str, dict], range_of=None):
    """``sup_over_box`` applied to each source's part of a sum: the terms of ``expr`` that read
    source j's states are relaxed over B_j alone (the terms reading no source stay as they are).
    Returns (relaxed_expr, leftover_symbols in source order)."""
    owner = {sym: name for name, bx in source_boxes.items() for sym in bx}
    base, parts = [], {name: [] for name in source_boxes}
    for term in sp.Add.make_args(expr):
        touched = [name for name in source_boxes if any(owner.get(s) == name for s in term.free_symbols)]
        if not touched:
            base.append(term)
        elif len(touched) == 1:
            parts[touched[0]].append(term)
        else:  # a term reading two sources at once: relaxed over both boxes together
            parts.setdefault(tuple(touched), []).append(term)
    out, leftover = sp.Add(*base), []
    for key, terms in parts.items():
        if not terms:
            continue
        names = key if isinstance(key, tuple) else (key,)
        box = {s: b for name in names for s, b in source_boxes[name].items()}
        relaxed, left = sup_over_box(sp.Add(*terms), box, range_of)
        out, leftover = out + relaxed, leftover + left
    return out, leftover


def _used_functions(ob: Obligation, exprs) -> dict:
    names = {type(f).__name__ for e in exprs for f in e.atoms(sp.core.function.AppliedUndef)}
    return {k: v for k, v in ob.functions.items() if k in names}


def sources_to_boxes(ob: Obligation, source_boxes: dict[str, dict], *, meta: dict | None = None,
                     range_of=None) -> Obligation:
    """Replace the source subsystems' region constraints by their boxes (see the module doc).

    ``source_boxes``: source subsystem -> {state symbol: (lo, hi)}, each box enclosing that source's
    part of the region (the caller certifies it). Constraints reading only source states are
    dropped; a constraint reading target and source states must be a lower bound (``expr >= lo``:
    it describes a violating set, which relaxation may only enlarge); the goal is relaxed upward."""
    src_syms = {s for bx in source_boxes.values() for s in bx}
    region, leftover = [], []
    for c in ob.region:
        free = c.expr.free_symbols
        if not (free & src_syms):
            region.append(c)
            continue
        if free <= src_syms:
            continue  # a source's own set: enclosed by its box
        if c.hi is not None:
            raise ValueError(f"{ob.id}: a constraint bounded above cannot be relaxed over the sources")
        relaxed, left = sup_over_sources(c.expr, source_boxes, range_of)
        region.append(Constraint(relaxed, c.lo, None))
        leftover += left
    goal, left = sup_over_sources(ob.goal, source_boxes, range_of)
    leftover += [s for s in left if s not in leftover]
    keep = [v for v in ob.variables if v not in src_syms]
    variables = tuple(keep) + tuple(leftover)
    box = {v: ob.box[v] for v in keep}
    for name, bx in source_boxes.items():
        box.update({s: bx[s] for s in leftover if s in bx})
    exprs = [goal] + [c.expr for c in region]
    functions = _used_functions(ob, exprs)
    return replace(ob, variables=variables, box=box, region=tuple(region), goal=goal, functions=functions,
                   needs=needs_of(exprs, functions), meta=dict(ob.meta if meta is None else meta))


def restrict_box(ob: Obligation, box: dict[sp.Symbol, tuple[Fraction, Fraction]]) -> Obligation:
    """The root box narrowed to ``box`` on the variables it names (an enclosure of the region there)."""
    new = dict(ob.box)
    for v, (lo, hi) in box.items():
        if v in new:
            new[v] = (lo, hi)
    return replace(ob, box=new)


def split_separable(ob: Obligation, groups: list[tuple[str, tuple[sp.Symbol, ...]]]) -> list[Obligation] | None:
    """One query ``<id>.<suffix>`` per group when the goal is a sum of parts each reading one
    group's variables and every region constraint reads one group only (a product set); the parts'
    sups add up to the sup of the goal. Zero parts are left out. None when the goal does not split."""
    sets = [set(syms) for _, syms in groups]
    parts = [sp.Integer(0) for _ in groups]
    for term in sp.Add.make_args(ob.goal):
        free = term.free_symbols
        k = next((k for k, g in enumerate(sets) if free <= g), None)
        if k is None:
            return None
        parts[k] += term
    if any(not any(c.expr.free_symbols <= g for g in sets) for c in ob.region):
        return None
    out = []
    for (suffix, syms), g, part in zip(groups, sets, parts):
        if part == 0:
            continue
        region = tuple(c for c in ob.region if c.expr.free_symbols <= g)
        variables = tuple(v for v in ob.variables if v in g)
        out.append(replace(ob, id=f"{ob.id}.{suffix}", variables=variables, box={v: ob.box[v] for v in variables},
                           region=region, goal=part, functions=_used_functions(ob, [part] + [c.expr for c in region])))
    return out


def band_statement(violation: Obligation, inner: Fraction, eps: Fraction, id_: str, meta: dict) -> Obligation:
    """From ``sup V over {V <= v, F >= -eps}`` (region: the sublevel constraint, then the violation
    constraint) the plain statement ``inner <= V <= v  =>  F <= -eps``."""
    level, violating = violation.region
    return replace(violation, id=id_, region=(Constraint(violation.goal, inner, level.hi),), goal=violating.expr,
                   bound=-Fraction(eps), meta=meta)
