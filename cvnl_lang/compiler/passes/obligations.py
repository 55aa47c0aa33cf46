"""Compositional obligations: one :class:`Obligation` per inequality instance of the paper (Props. 1-2, Sec. IV).

Every builder returns "for all variables in the subsystems' boxes with the region constraints: goal <= bound".
Passing ``None`` for the constant being certified (``r``, ``g``, the levels' bound) gives the optimisation-query
form (``bound=None``: "sup goal over the region"), which the built-in verifier answers directly.

Conventions (soundness):
- every sublevel set is intersected with the subsystem's box (all variables are box-bounded), and nothing else:
  no silent ``0 <= V`` (the paper's code added it);
- ``eps`` is the required decrease margin, a positive number: the paper's "<= eps < 0" is our "<= -eps";
- matrix 2-norms are bounded by the Frobenius norm, stated as "sum of squared entries <= r^2";
- levels given as floats are read through their shortest decimal text (0.2243 -> 2243/10000), i.e. the number the
  user wrote, then kept exact.
"""
from __future__ import annotations

from dataclasses import replace
from fractions import Fraction
from typing import Mapping

import sympy as sp

from cvnl_lang import functions as function_table

from cvnl_lang.compiler.ir import SystemIR
from cvnl_lang.compiler.obligation import Constraint, Obligation
from cvnl_lang.compiler.passes.candidates import Candidate, evaluate_candidate
from cvnl_lang.compiler.symbolic import subsystem_symbols


def exact(v) -> Fraction:
    """An exact Fraction from a Fraction/int/str/float (floats via their shortest repr: what the user wrote)."""
    if isinstance(v, Fraction):
        return v
    if isinstance(v, bool):
        raise TypeError("a level cannot be a boolean")
    if isinstance(v, int):
        return Fraction(v)
    if isinstance(v, float):
        return Fraction(repr(float(v)))
    if isinstance(v, sp.Rational):
        return Fraction(int(v.p), int(v.q))
    return Fraction(str(v))


def _rat(v: Fraction) -> sp.Rational:
    return sp.Rational(v.numerator, v.denominator)


def _vars_and_box(ir: SystemIR, subs) -> tuple[tuple[sp.Symbol, ...], dict]:
    variables, box = [], {}
    for name in subs:
        sub = ir.subsystem(name)
        for sym, st in zip(subsystem_symbols(sub), sub.states):
            variables.append(sym)
            box[sym] = (Fraction(st.lo), Fraction(st.hi))
    return tuple(variables), box


def needs_of(exprs, functions) -> frozenset[str]:
    """The function symbols an obligation applies (``Obligation.needs``): elementary functions by
    name, a network by its activation, and ``sqrt``/``pow`` for non-integer powers."""
    out: set[str] = set()
    for e in exprs:
        for f in sp.sympify(e).atoms(sp.Function):
            if isinstance(f, sp.core.function.AppliedUndef):
                nf = functions.get(f.func.__name__)
                if nf is not None:
                    out.add(nf.activation)
            else:  # a table function by its table name (Abs -> abs); anything else by its class name
                out.add(function_table.needs_name(type(f)) or type(f).__name__)
        for p in sp.sympify(e).atoms(sp.Pow):
            if not p.exp.is_Integer:
                out.add("sqrt" if p.exp == sp.Rational(1, 2) else "pow")
    return frozenset(out)


def local_frobenius_goal(sd) -> sp.Expr:
    """||P_i Dg_i(x)||_F^2: Step 1's remainder norm, and the isolated local level's."""
    return sp.Add(*[e ** 2 for e in sd.P * sd.Dg])


def coupling_frobenius_goal(sd_target, cd) -> sp.Expr:
    """||P_i DG_ij(x_i, x_j)||_F^2, expanded so that it splits into a target and a source part
    where it can (``relax.split_separable``)."""
    return sp.expand(sp.Add(*[e ** 2 for e in sd_target.P * cd.DG]))


def _span_sub(ir: SystemIR, name: str):
    return ir.subsystem(name).span


def _span_lyap(ir: SystemIR, name: str, kind: str):
    ly = ir.lyapunov_for(name, kind)
    return ly.span if (ly is not None and ly.span is not None) else ir.subsystem(name).span


def _span_coupling(ir: SystemIR, target: str, source: str):
    for c in ir.couplings:
        if c.target == target and c.source == source and c.span is not None:
            return c.span
    return _span_sub(ir, target)


def _meta(ir: SystemIR, subsystems, **kw) -> dict:
    out = {"subsystems": list(subsystems), "delta": ir.strategy.delta}
    out.update({k: (str(v) if isinstance(v, Fraction) else v) for k, v in kw.items()})
    return out


def _make(ir, id_, kind, subs, region, goal, bound, origin, functions=None, extra=(), **meta) -> Obligation:
    variables, box = _vars_and_box(ir, subs)
    functions = dict(functions or {})
    exprs = [goal] + [c.expr for c in region] + list(extra)
    return Obligation(id=id_, kind=kind, variables=variables, box=box, region=tuple(region), goal=goal,
                      bound=None if bound is None else Fraction(bound), origin=origin, functions=functions,
                      needs=needs_of(exprs, functions), meta=_meta(ir, subs, **meta))


def _quad_V(der, sub: str) -> sp.Expr:
    return der.subsystems[sub].V


# ---------------------------------------------------------------- local stability (Prop. 1)
def local(ir: SystemIR, der, sub: str, c, r=None, margin=None) -> Obligation:
    """ineq1: ||P_i Dg_i(x)||_F^2 <= r^2 on P_i(c) ∩ box.  id ``local.<S>``."""
    sd = der.subsystems[sub]
    goal = local_frobenius_goal(sd)
    c = exact(c)
    bound = None if r is None else exact(r) ** 2
    return _make(ir, f"local.{sub}", "local", [sub], [Constraint(_quad_V(der, sub), None, c)], goal, bound,
                 _span_sub(ir, sub), level=c, r=None if r is None else exact(r), form="frobenius_squared")


def local_isolated(ir: SystemIR, der, sub: str, c, margin) -> Obligation:
    """The isolated local condition 2||P Dg||_F <= lambda_min(Q) - margin on P_i(c) ∩ box, as
    ||P Dg||_F^2 <= ((lambda_min(Q)_lo - margin) / 2)^2 with a rigorous lower bound of lambda_min(Q).

    It implies Vdot <= -margin |x|^2 on the (convex) set, since g(x) = int_0^1 Dg(s x) x ds."""
    sd = der.subsystems[sub]
    lam = sd.lam_min_Q_enclosure.lo
    half = (lam - exact(margin)) / 2
    if half <= 0:
        raise ValueError(f"margin {margin} is not below lambda_min(Q) of {sub}")
    goal = local_frobenius_goal(sd)
    c = exact(c)
    return _make(ir, f"local.{sub}", "local", [sub], [Constraint(_quad_V(der, sub), None, c)], goal, half ** 2,
                 _span_sub(ir, sub), level=c, margin=exact(margin), lam_min_Q_lo=lam, form="isolated")


def local_gain(ir: SystemIR, der, target: str, source: str, ci, cj, r=None) -> Obligation:
    """ineq2: ||P_i DG_ij(x_i, x_j)||_F^2 <= r^2 on P_i(c_i) × P_j(c_j) (∩ boxes).  id ``local_gain.<T>.<S>``."""
    sd = der.subsystems[target]
    cd = der.couplings[(target, source)]
    goal = coupling_frobenius_goal(sd, cd)
    ci, cj = exact(ci), exact(cj)
    region = [Constraint(_quad_V(der, target), None, ci), Constraint(_quad_V(der, source), None, cj)]
    return _make(ir, f"local_gain.{target}.{source}", "local_gain", [target, source], region, goal,
                 None if r is None else exact(r) ** 2, _span_coupling(ir, target, source),
                 levels={target: str(ci), source: str(cj)}, r=None if r is None else exact(r))



def local_weighted(ir: SystemIR, der, sub: str, c, rho=None) -> Obligation:
    """Weighted Step 1: ||P_i^(1/2) Dg_i P_i^(-1/2)||_F^2 <= rho^2 on P_i(c) ∩ box.  id ``local_w.<S>``."""
    from cvnl_lang.compiler.passes.weighted_norms import remainder_goal
    c = exact(c)
    return _make(ir, f"local_w.{sub}", "local", [sub], [Constraint(_quad_V(der, sub), None, c)],
                 remainder_goal(der.subsystems[sub]), None if rho is None else exact(rho) ** 2, _span_sub(ir, sub),
                 level=c, form="weighted_frobenius_squared")


def local_weighted_gain(ir: SystemIR, der, target: str, source: str, which: str, ci, cj, r=None) -> Obligation:
    """Weighted Step 1 coupling gains on P_i(c_i) × P_j(c_j) (∩ boxes): ``which`` = "own" bounds
    ||P_i^(1/2) D_{x_i}G_ij P_i^(-1/2)||_F^2 (a_ij^2), "other" ||P_i^(1/2) D_{x_j}G_ij P_j^(-1/2)||_F^2
    (b_ij^2).  id ``local_w_gain.<T>.<S>.<which>``."""
    from cvnl_lang.compiler.passes.weighted_norms import coupling_goals
    own, other = coupling_goals(der.subsystems[target], der.subsystems[source], der.couplings[(target, source)])
    ci, cj = exact(ci), exact(cj)
    region = [Constraint(_quad_V(der, target), None, ci), Constraint(_quad_V(der, source), None, cj)]
    return _make(ir, f"local_w_gain.{target}.{source}.{which}", "local_gain", [target, source], region,
                 own if which == "own" else other, None if r is None else exact(r) ** 2,
                 _span_coupling(ir, target, source), levels={target: str(ci), source: str(cj)})

# ---------------------------------------------------------------- isolated certificates
_SHORT = {"quadratic": "quad", "neural": "neural", "polynomial": "poly"}
_ROA_KIND = {"quadratic": "quad_roa", "neural": "neural_roa", "polynomial": "poly_roa"}


def _field(der, sub: str) -> sp.Matrix:
    return der.subsystems[sub].f


def roa(ir: SystemIR, der, cand: Candidate, c1, c2, eps) -> Obligation:
    """Isolated band condition c1 <= V <= c2 ⇒ ∇V·f <= -eps (∩ box).  Query form (c2 None is not allowed;
    eps None): sup ∇V·f on the band.  Pair it with ``box(..., c2)`` to keep {V <= c2} off the box boundary."""
    kind = _ROA_KIND[cand.kind]
    sub = cand.subsystem
    c1, c2 = exact(c1), exact(c2)
    goal = cand.lie_derivative(_field(der, sub))
    bound = None if eps is None else -exact(eps)
    return _make(ir, f"{kind}.{sub}", kind, [sub], [Constraint(cand.V, c1, c2)], goal, bound,
                 _span_lyap(ir, sub, cand.kind), cand.functions, candidate=cand.kind, levels=[str(c1), str(c2)],
                 eps=None if eps is None else exact(eps))


def box(ir: SystemIR, der, cand: Candidate, c, gap=None) -> list[Obligation]:
    """{V <= c} stays off the box boundary: on each face, V >= c + gap (strict by the positive ``gap``; default the
    strategy margin). One obligation per face, stated as sup(-V) on the face <= -(c + gap).
    ids ``box.<S>.<state>.lo`` / ``.hi``."""
    sub = cand.subsystem
    c = exact(c)
    gap = exact(ir.strategy.margin if gap is None else gap)
    if gap <= 0:
        raise ValueError("box gap must be positive (V > c strictly on the boundary)")
    out = []
    for sym, st in zip(cand.symbols, ir.subsystem(sub).states):
        for side, val in (("lo", Fraction(st.lo)), ("hi", Fraction(st.hi))):
            ob = _make(ir, f"box.{sub}.{_SHORT[cand.kind]}.{st.name}.{side}", "box", [sub], [], -cand.V, -(c + gap),
                       _span_lyap(ir, sub, cand.kind), cand.functions, candidate=cand.kind, level=c, gap=gap,
                       face=f"{st.name}={side}")
            bx = dict(ob.box)
            bx[sym] = (val, val)
            out.append(replace(ob, box=bx))
    return out


def _witness_point(ir: SystemIR, cand: Candidate, c: Fraction, grid: int = 41) -> list[Fraction] | None:
    """A short-decimal point of the box with V(point) <= c, found on a grid (float64; the obligation re-checks it)."""
    import itertools

    import numpy as np

    states = ir.subsystem(cand.subsystem).states
    axes = [np.linspace(float(Fraction(s.lo)), float(Fraction(s.hi)), grid) for s in states]
    axes = [np.concatenate([[0.0], a]) if float(Fraction(s.lo)) <= 0 <= float(Fraction(s.hi)) else a
            for a, s in zip(axes, states)]
    if cand.kind == "neural":  # all grid points in one batch: one network pass instead of one per point
        from cvnl_lang.compiler.passes.candidates import mlp_forward
        short = [np.array([round(float(v), 6) for v in a]) for a in axes]  # the points' short decimals
        X = np.stack([m.ravel() for m in np.meshgrid(*short, indexing="ij")], axis=1)  # product order
        values = mlp_forward(next(iter(cand.functions.values())), X)
        k = int(np.argmin(values))  # the first minimum, as the loop below picks it
        if not values[k] <= float(c):
            return None
        return [Fraction(repr(float(v))) for v in X[k]]
    best, best_v = None, None
    for p in itertools.product(*axes):
        pt = [Fraction(repr(round(float(v), 6))) for v in p]
        v = evaluate_candidate(cand, [float(q) for q in pt])
        if best_v is None or v < best_v:
            best, best_v = pt, v
        if cand.kind == "quadratic" and all(q == 0 for q in pt):
            break  # V(0) = 0 is the minimum of a positive definite quadratic form
    if best_v is None or best_v > float(c):
        return None
    return best


def nonempty(ir: SystemIR, der, cand: Candidate, c, point=None) -> Obligation:
    """{V <= c} ∩ box is non-empty: V(point) <= c at a fixed witness point (a ground, exactly checkable
    statement). The point is searched on a grid when not given; ValueError if none is found (level below min V)."""
    c = exact(c)
    pt = [exact(v) for v in point] if point is not None else _witness_point(ir, cand, c)
    if pt is None:
        raise ValueError(f"no point of the box of {cand.subsystem} with V <= {c}: the level is below min V")
    ob = _make(ir, f"nonempty.{cand.subsystem}", "nonempty", [cand.subsystem], [], cand.V, c,
               _span_lyap(ir, cand.subsystem, cand.kind), cand.functions, candidate=cand.kind, level=c,
               point=[str(v) for v in pt])
    bx = {s: (v, v) for s, v in zip(ob.variables, pt)}
    return replace(ob, box=bx)


def neural_incl(ir: SystemIR, der, cand_neural: Candidate, c1, P_level) -> Obligation:
    """{V <= c1} ∩ box ⊂ {x^T P x <= P_level}.  Query form (P_level None): sup x^T P x on {V <= c1}."""
    sub = cand_neural.subsystem
    c1 = exact(c1)
    return _make(ir, f"neural_incl.{sub}", "neural_incl", [sub], [Constraint(cand_neural.V, None, c1)],
                 _quad_V(der, sub), None if P_level is None else exact(P_level), _span_lyap(ir, sub, "neural"),
                 cand_neural.functions, level=c1, P_level=None if P_level is None else exact(P_level))


# ---------------------------------------------------------------- reachability (Prop. 2, Sec. IV-C)
def _coupling_field(der, target: str, source: str) -> sp.Matrix:
    return der.couplings[(target, source)].G


def gain(ir: SystemIR, der, cand_i: Candidate, cand_j: Candidate, vi, vj, g=None) -> Obligation:
    """ineq4: ∇V_i(x_i)·G_ij(x_i, x_j) <= g_ij on V_i(v_i) × V_j(v_j) (∩ boxes).  id ``gain.<T>.<S>``."""
    i, j = cand_i.subsystem, cand_j.subsystem
    vi, vj = exact(vi), exact(vj)
    goal = cand_i.lie_derivative(_coupling_field(der, i, j))
    region = [Constraint(cand_i.V, None, vi), Constraint(cand_j.V, None, vj)]
    fns = {**cand_i.functions, **cand_j.functions}
    return _make(ir, f"gain.{i}.{j}", "gain", [i, j], region, goal, None if g is None else exact(g),
                 _span_coupling(ir, i, j), fns, candidate=cand_i.kind, levels={i: str(vi), j: str(vj)},
                 g=None if g is None else exact(g))


def reach(ir: SystemIR, der, cand_i: Candidate, ci, vi, gains_sum, eps) -> Obligation:
    """ineq5: ∇V_i·f_i + Σ_j g_ij <= -eps on the band c_i <= V_i <= v_i (∩ box), stated as
    ∇V_i·f_i <= -eps - Σ_j g_ij.  Query form (gains_sum or eps None): sup ∇V_i·f_i on the band."""
    sub = cand_i.subsystem
    ci, vi = exact(ci), exact(vi)
    bound = None if (gains_sum is None or eps is None) else -exact(eps) - exact(gains_sum)
    return _make(ir, f"reach.{sub}", "reach", [sub], [Constraint(cand_i.V, ci, vi)],
                 cand_i.lie_derivative(_field(der, sub)), bound, _span_lyap(ir, sub, cand_i.kind), cand_i.functions,
                 candidate=cand_i.kind, levels=[str(ci), str(vi)],
                 gains_sum=None if gains_sum is None else exact(gains_sum), eps=None if eps is None else exact(eps))


def reach_direct(ir: SystemIR, der, cand_i: Candidate, cands_j: Mapping[str, Candidate], ci, vi,
                 vjs: Mapping[str, object], eps) -> Obligation:
    """ineq3: ∇V_i·(f_i + Σ_j G_ij) <= -eps for c_i <= V_i <= v_i and every x_j in V_j(v_j) (∩ boxes)."""
    sub = cand_i.subsystem
    ci, vi = exact(ci), exact(vi)
    sources = [s for (t, s) in der.couplings if t == sub and s in cands_j]
    # ∇V_i·f_i + Σ_j ∇V_i·G_ij term by term: the expression the reach queries decide (queries.reach_violation)
    total = cand_i.lie_derivative(_field(der, sub))
    for j in sources:
        total = total + cand_i.lie_derivative(_coupling_field(der, sub, j))
    region = [Constraint(cand_i.V, ci, vi)] + [Constraint(cands_j[j].V, None, exact(vjs[j])) for j in sources]
    fns = dict(cand_i.functions)
    for j in sources:
        fns.update(cands_j[j].functions)
    return _make(ir, f"reach_direct.{sub}", "reach_direct", [sub] + sources, region, total,
                 None if eps is None else -exact(eps), _span_lyap(ir, sub, cand_i.kind), fns,
                 candidate=cand_i.kind, levels={sub: [str(ci), str(vi)], **{j: str(exact(vjs[j])) for j in sources}},
                 eps=None if eps is None else exact(eps))
