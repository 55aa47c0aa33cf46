"""Re-check of ``cvnl.product/1`` certificates (separable goals c * phi_1 * ... * phi_K).

Re-derived here from the obligation, trusting nothing but the certificate's claims:
  * c * phi_1 * ... * phi_K rebuilds the obligation's goal exactly (sympy structural equality);
  * the factor variable groups are disjoint, each factor and each listed region constraint uses
    only its group's variables, and every region constraint is listed exactly once;
  * each factor's certificates (re-checked by ``recheck_certificate``; both must be present) show
    lower <= phi_k <= upper over its group box and region;
  * the maximum of c * prod v_k over the vertices v_k in {lower_k, upper_k} (exact rationals) is
    <= the certificate bound, itself <= the obligation's bound.
An "empty" certificate (bound null) instead needs one factor whose sup certificate shows its
region empty (all leaves region leaves).
"""
from __future__ import annotations

import itertools
from fractions import Fraction

import sympy as sp
from sympy.core.function import AppliedUndef

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.verify.bnb_format import leaf_tests

from .serialize import expr_from_json, parse_frac


def _syms(e) -> set:
    out = set(e.free_symbols)
    for a in e.atoms(AppliedUndef):
        out |= set(a.args)
    return {s for s in out if isinstance(s, sp.Symbol)}


def recheck_product(ob: Obligation, cert: dict, recheck) -> tuple[bool, dict]:
    details: dict = {"obligation": ob.id, "leaves": 0, "failures": [], "factors": []}
    fail = details["failures"]
    by_name = {str(v): v for v in ob.variables}
    const = parse_frac(cert["constant"])
    factors = cert["factors"]
    if const is None or not isinstance(factors, list):
        fail.append("product certificate without a constant or a factor list")
        return False, details
    seen_vars: set = set()
    seen_region: list[int] = []
    exprs = []
    for k, fc in enumerate(factors):
        vs = tuple(by_name[n] for n in fc["variables"])
        if seen_vars & set(vs):
            fail.append(f"factor {k} shares variables with another factor")
        seen_vars |= set(vs)
        phi = expr_from_json(fc["goal"], set(by_name), {n: len(f.inputs) for n, f in ob.functions.items()})
        exprs.append(phi)
        region = tuple(ob.region[i] for i in fc["region"])
        seen_region += list(fc["region"])
        if not _syms(phi) <= set(vs) or any(not _syms(c.expr) <= set(vs) for c in region):
            fail.append(f"factor {k} uses variables outside its group")
        base = Obligation(id=f"{ob.id}#{k}", kind=ob.kind, variables=vs, box={v: ob.box[v] for v in vs},
                          region=region, goal=phi, bound=None, functions=ob.functions)
        for key, goal, name in (("sup_certificate", phi, "upper"), ("inf_certificate", -phi, "lower")):
            sub = fc[key]
            if not isinstance(sub, dict):   # every factor range the claim uses must be shown
                fail.append(f"factor {k}: no {key} to re-check")
                continue
            b = sub.get("bound")
            sub_ob = Obligation(id=sub.get("obligation", ""), kind=ob.kind, variables=vs, box=base.box,
                                region=region, goal=goal, bound=None if b is None else parse_frac(b),
                                functions=ob.functions)
            claimed = parse_frac(fc[name])
            if b is not None and claimed is not None:
                want = claimed if name == "upper" else -claimed
                if parse_frac(b) != want:
                    fail.append(f"factor {k}: {key} bound does not match the claimed {name}")
            ok, d = recheck(sub_ob, sub)
            details["leaves"] += d.get("leaves", 0)
            details["factors"].append({"factor": k, "which": key, "ok": ok})
            if not ok:
                fail.extend(f"factor {k} {key}: {m}" for m in d["failures"])
    if sorted(seen_region) != list(range(len(ob.region))):
        fail.append("region constraints are not partitioned among the factors")
    if sp.Mul(sp.Rational(const.numerator, const.denominator), *exprs) != ob.goal:
        fail.append("the factors do not rebuild the goal")
    bound = parse_frac(cert.get("bound"))
    if bound is None:
        empty = any(isinstance(fc["sup_certificate"], dict) and fc["sup_certificate"].get("bound") is None
                    and bool((leaf_tests(fc["sup_certificate"]) > 0).all()) for fc in factors)
        if not empty:
            fail.append("empty-region claim without an all-region factor certificate")
    else:
        if ob.bound is not None and bound > Fraction(ob.bound):
            fail.append("certificate bound exceeds the obligation's bound")
        ranges = []
        for fc in factors:
            lo, hi = parse_frac(fc["lower"]), parse_frac(fc["upper"])
            if lo is None or hi is None:
                fail.append("a factor range is missing")
                break
            ranges.append((lo, hi))
        else:
            top = max(_prod(const, ch) for ch in itertools.product(*ranges))
            if top > bound:
                fail.append(f"vertex maximum {float(top)} exceeds the bound {float(bound)}")
    return (not fail), details


def _prod(c: Fraction, vals) -> Fraction:
    for v in vals:
        c *= v
    return c
