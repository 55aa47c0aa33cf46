"""Agreement with z3 on random polynomial obligations in 2-4 variables: the built-in verifier is
never PROVED where z3 finds a model of the negation, and never REFUTED where z3 proves it."""
from __future__ import annotations

from fractions import Fraction as F

import numpy as np
import pytest
import sympy as sp
import z3

from cvnl_lang.compiler.obligation import Constraint
from cvnl_lang.verify.arb import recheck_certificate
from cvnl_lang.verify.builtin import VerifierOptions, prove
from test_verifier_helpers import FUZZ_SCALE, box_of, confirm_counterexample, obligation, random_poly
from marks import fast_first

N_CASES = max(4, int(8 * FUZZ_SCALE))


def _to_z3(e, zv):
    """sympy polynomial -> z3 term, exactly (integer/rational coefficients)."""
    poly = sp.Poly(e, *zv.keys())
    total = z3.RealVal(0)
    for monom, coef in poly.terms():
        q = sp.Rational(coef)
        term = z3.RealVal(f"{q.p}/{q.q}")
        for s, p in zip(zv.keys(), monom):
            for _ in range(p):
                term = term * zv[s]
        total = total + term
    return total


def _z3_check(ob):
    zv = {v: z3.Real(str(v)) for v in ob.variables}
    s = z3.Solver()
    s.set("timeout", 4000)
    for v in ob.variables:
        lo, hi = ob.box[v]
        s.add(zv[v] >= z3.RealVal(f"{lo.numerator}/{lo.denominator}"),
              zv[v] <= z3.RealVal(f"{hi.numerator}/{hi.denominator}"))
    for c in ob.region:
        ce = _to_z3(c.expr, zv)
        if c.lo is not None:
            s.add(ce >= z3.RealVal(f"{c.lo.numerator}/{c.lo.denominator}"))
        if c.hi is not None:
            s.add(ce <= z3.RealVal(f"{c.hi.numerator}/{c.hi.denominator}"))
    b = ob.bound
    s.add(_to_z3(ob.goal, zv) > z3.RealVal(f"{b.numerator}/{b.denominator}"))
    return s.check()


@pytest.mark.parametrize("n", fast_first([2, 3, 4], 2))
def test_agrees_with_z3(n):
    rng = np.random.default_rng(40 + n)
    syms = sp.symbols(" ".join(f"S1.x{k + 1}" for k in range(n)), real=True)
    counts = {"PROVED": 0, "REFUTED": 0, "UNKNOWN": 0}
    for case in range(N_CASES):
        goal = random_poly(syms, 3, rng, terms=5)
        region = ()
        if case % 2:
            region = (Constraint(sum(s ** 2 for s in syms), hi=F(int(rng.integers(2, 9)), 4)),)
        # a bound near the sampled maximum: either side of it, so both answers occur
        pts = rng.uniform(-1, 1, size=(4000, n))
        f = sp.lambdify(syms, goal, "numpy")
        vals = np.broadcast_to(f(*pts.T), (4000,))
        if region:
            vals = vals[(pts ** 2).sum(1) <= float(region[0].hi)]
        top = float(vals.max()) if vals.size else 0.0
        offsets = [-0.05, 0.05, 0.3] if n < 4 else [-0.05, 0.5, 1.0]   # 4-D: sampled maxima are rougher
        bound = F(top + float(rng.choice(offsets))).limit_denominator(1000)
        ob = obligation(goal, syms, box_of(syms, -1, 1), bound, region, oid=f"z3.{n}.{case}")
        r = prove(ob, VerifierOptions(time_limit_s=6, max_boxes=20_000))   # UNKNOWN is allowed
        counts[r.status] += 1
        z = _z3_check(ob)
        if r.status == "PROVED":
            assert z != z3.sat, f"PROVED but z3 found a model: {goal} <= {bound}"
            ok, details = recheck_certificate(ob, r.certificate)     # every certificate is re-checked
            assert ok, details["failures"]
        if r.status == "REFUTED":
            assert z != z3.unsat, f"REFUTED but z3 proved it: {goal} <= {bound}"
            assert confirm_counterexample(ob, r.counterexample)
    assert counts["PROVED"] > 0 and counts["REFUTED"] > 0, counts
