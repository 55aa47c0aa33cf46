"""Separable goals: c * phi_1(x_G1) * ... * phi_K(x_GK) over a product region.

``detect`` groups the variables into independent components (variables sharing a goal factor
or a region constraint are joined); when the goal's factors fall into two or more components,
sup of the product is the maximum over the vertices of the factor ranges (the product is
multilinear in the factor values), so K low-dimensional sup/inf queries replace one
high-dimensional search: for the paper's gain terms dV_i/dx_i2(x_i) * M x_i1 * x_j2, two 2-D
problems instead of one 4-D.

Soundness: each factor's range is certified inside [L_k, U_k] (U_k = sup upper bound, L_k = -sup(-phi)
upper bound); then sup <= max over vertices of c * prod v_k, v_k in {L_k, U_k}, computed exactly in
rationals. The lower bound comes from joining the factors' feasible witnesses (a product region
point) and evaluating the whole goal there with outward rounding.
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, replace
from fractions import Fraction

import sympy as sp
from sympy.core.function import AppliedUndef

from cvnl_lang.compiler.obligation import Obligation

from .confirm import confirmed_witness
from .evaluator import Evaluator
from .program import fraction_enclosure, sympy_number_fraction

PRODUCT_FORMAT = "cvnl.product/1"


@dataclass
class Group:
    variables: tuple
    factor: sp.Expr
    region_index: tuple[int, ...]


@dataclass
class Split:
    constant: Fraction
    groups: list[Group]


def detect(ob: Obligation) -> Split | None:
    goal = ob.goal
    if not isinstance(goal, sp.Mul):
        return None
    coeff, factors = goal.as_coeff_mul()
    try:
        const = sympy_number_fraction(coeff)
    except ValueError:
        return None
    parent = {v: v for v in ob.variables}

    def find(v):
        while parent[v] != v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    def join(syms):
        syms = [s for s in syms]
        for s in syms:
            if s not in parent:
                return False
        for a, b in zip(syms, syms[1:]):
            parent[find(a)] = find(b)
        return True

    fsyms = []
    for f in factors:
        s = _symbols(f)
        if not s or not join(sorted(s, key=str)):
            return None          # a non-numeric constant factor or a foreign symbol
        fsyms.append(s)
    for c in ob.region:
        cs = _symbols(c.expr)
        if not cs or not join(sorted(cs, key=str)):
            return None          # a constant constraint or a foreign symbol: use the generic search
    comps: dict = {}
    for f, s in zip(factors, fsyms):
        comps.setdefault(find(next(iter(s))), []).append(f)
    if len(comps) < 2:
        return None
    groups = []
    region_roots = {}
    for k, c in enumerate(ob.region):
        s = _symbols(c.expr)
        root = find(next(iter(s))) if s else None
        region_roots.setdefault(root, []).append(k)
    for root, fs in comps.items():
        vs = tuple(v for v in ob.variables if find(v) == root)
        groups.append(Group(vs, sp.Mul(*fs), tuple(region_roots.pop(root, []))))
    for root, ks in region_roots.items():   # constraints on variables the goal does not use: feasibility only
        vs = tuple(v for v in ob.variables if root is not None and find(v) == root)
        groups.append(Group(vs, sp.Integer(1), tuple(ks)))
    return Split(const, groups)


def _symbols(e) -> set:
    out = set(e.free_symbols)
    for a in e.atoms(AppliedUndef):
        out |= set(a.args)
    return {s for s in out if isinstance(s, sp.Symbol)}


def sub_obligation(ob: Obligation, k: int, g: Group, negate: bool) -> Obligation:
    vs = g.variables
    return Obligation(id=f"{ob.id}#{k}{'-' if negate else '+'}", kind=ob.kind, variables=vs,
                      box={v: ob.box[v] for v in vs}, region=tuple(ob.region[i] for i in g.region_index),
                      goal=-g.factor if negate else g.factor, bound=None,
                      functions={n: f for n, f in ob.functions.items()})


def vertex_max(const: Fraction, ranges: list[tuple[Fraction, Fraction]]) -> Fraction:
    best = None
    for choice in itertools.product(*ranges):
        p = const
        for v in choice:
            p *= v
        best = p if best is None or p > best else best
    return best


def sup_separable(ob: Obligation, split: Split, tol: float, opt, sup_fn, t0: float):
    """SupResult for a separable goal; factor sups are refined until the product gap is <= tol."""
    from cvnl_lang.verify.arb.serialize import expr_to_json
    from .search import SupResult
    ev = Evaluator(ob, bound=None)
    # per-factor tolerances: the product's gap is about sum_k gap_k * |c| prod_{j != k} max|phi_j|;
    # the magnitudes come from one coarse (root-box) pass, itself a sound bound
    coarse = replace(opt, max_boxes=1, certificate=False)
    mags = []
    for k, g in enumerate(split.groups):
        a = sup_fn(sub_obligation(ob, k, g, False), math.inf, coarse)
        b = sup_fn(sub_obligation(ob, k, g, True), math.inf, coarse)
        mags.append(max(abs(a.upper), abs(b.upper), 1e-300) if math.isfinite(a.upper) and math.isfinite(b.upper)
                    else 1.0)
    K = len(split.groups)
    tol_k = []
    for k in range(K):
        others = abs(float(split.constant)) * math.prod(mags[j] for j in range(K) if j != k)
        tol_k.append(tol / (2.0 * K * max(others, 1e-300)))
    processed = 0
    while True:
        hi_res, lo_res = [], []
        for k, g in enumerate(split.groups):
            o = replace(opt, time_limit_s=max(0.0, opt.time_limit_s - (time.perf_counter() - t0)))
            hi_res.append(sup_fn(sub_obligation(ob, k, g, False), tol_k[k], o))
            lo_res.append(sup_fn(sub_obligation(ob, k, g, True), tol_k[k], o))
        processed += sum(r.boxes_processed for r in hi_res + lo_res)
        if any(r.empty for r in hi_res):
            return SupResult(lower=-math.inf, upper=-math.inf, empty=True, boxes_processed=processed,
                             time_s=time.perf_counter() - t0, converged=True,
                             certificate=_cert(ob, split, hi_res, lo_res, None, expr_to_json))
        if any(not math.isfinite(r.upper) for r in hi_res + lo_res):
            return SupResult(lower=-math.inf, upper=math.inf, boxes_processed=processed,
                             time_s=time.perf_counter() - t0, reason="a factor is unbounded")
        ranges = [(-Fraction(lr.upper), Fraction(hr.upper)) for hr, lr in zip(hi_res, lo_res)]
        upper_q = vertex_max(split.constant, ranges)
        upper = fraction_enclosure(upper_q)[1]
        lower, witness = _witness_lower(ev, split, hi_res, lo_res)
        if witness is not None:
            lower, witness = confirmed_witness(ob, witness, lower)
        gap_ok = upper - lower <= tol
        spent = time.perf_counter() - t0 > opt.time_limit_s
        if gap_ok or spent or max(tol_k) < 1e-13:
            return SupResult(lower=lower, upper=upper, witness=witness, boxes_processed=processed,
                             time_s=time.perf_counter() - t0, converged=gap_ok,
                             reason=None if gap_ok else "factor tolerance or time exhausted",
                             certificate=_cert(ob, split, hi_res, lo_res, Fraction(upper), expr_to_json),
                             extra={"factors": len(split.groups)})
        tol_k = [t / 8.0 for t in tol_k]


def _witness_lower(ev: Evaluator, split: Split, hi_res, lo_res):
    import torch
    names = [str(v) for v in ev.variables]
    options = []
    for hr, lr in zip(hi_res, lo_res):
        options.append([w for w in (hr.witness, lr.witness) if w is not None])
    if any(not o for o in options):
        return -math.inf, None
    pts, dicts = [], []
    for choice in itertools.product(*options):
        d = {}
        for w in choice:
            d.update(w)
        for v in ev.variables:                  # variables the goal and region do not use
            d.setdefault(str(v), float(ev.root_lo[names.index(str(v))] * 0.5 + ev.root_hi[names.index(str(v))] * 0.5))
        dicts.append(d)
        pts.append([d[n] for n in names])
    gv, feas = ev.point_values(torch.tensor(pts, dtype=torch.float64))
    best, wit = -math.inf, None
    for k in range(len(pts)):
        if bool(feas[k]) and float(gv[0][k]) > best and ev.point_in_box_exactly(pts[k]):
            best, wit = float(gv[0][k]), dicts[k]
    return best, wit


def _cert(ob, split: Split, hi_res, lo_res, bound, expr_to_json) -> dict:
    def q(x):
        x = Fraction(x)
        return f"{x.numerator}/{x.denominator}"
    return {
        "format": PRODUCT_FORMAT, "obligation": ob.id, "constant": q(split.constant),
        "bound": None if bound is None else q(bound),
        "factors": [{"variables": [str(v) for v in g.variables], "goal": expr_to_json(g.factor),
                     "region": list(g.region_index),
                     "upper": None if hr.empty else q(hr.upper), "lower": None if lr.empty else q(-lr.upper),
                     "sup_certificate": hr.certificate, "inf_certificate": lr.certificate}
                    for g, hr, lr in zip(split.groups, hi_res, lo_res)],
    }
