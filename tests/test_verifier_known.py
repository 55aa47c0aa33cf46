"""Known-answer battery for the built-in verifier: near-tight true claims (margin 1e-6) are PROVED,
false claims are REFUTED with a point confirmed independently (arb), and budget/width limits give
UNKNOWN, never PROVED. Every certificate produced here passes the arb re-check."""
from __future__ import annotations

import math
from fractions import Fraction as F

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.compiler.obligation import Constraint
from cvnl_lang.verify.arb import recheck_certificate
from cvnl_lang.verify.bnb_format import leaf_tests
from cvnl_lang.verify.builtin import VerifierOptions, inf_level_violating, min_on_box_boundary, prove, sup
from test_verifier_helpers import box_of, confirm_counterexample, obligation, random_mlp

x, y = sp.symbols("S1.x1 S1.x2", real=True)
M = F(1, 10**6)
B11 = box_of((x, y), -1, 1)
SQRT_HALF = F(math.sqrt(0.5)).limit_denominator(10**12)   # within 1e-13 of sqrt(1/2)

# (name, goal, box, region, true max)
CASES = [
    ("quadratic", x ** 2 + y ** 2 - x * y, B11, (), F(3)),
    ("square_trap", -x * x, B11, (), F(0)),
    ("sin_peak", sp.sin(x), box_of((x, y), 0, 3), (), F(1)),
    ("exp_convex", 1 + x - sp.exp(x), B11, (), F(0)),
    ("disc_linear", x + y, B11, (Constraint(x ** 2 + y ** 2, hi=F(1, 4)),), SQRT_HALF),
    ("rational_constant", x * sp.Rational(1, 10), box_of((x, y), 0, 1), (), F(1, 10)),
    ("band", x * y, B11, (Constraint(x ** 2 + y ** 2, lo=F(1, 2), hi=F(1)),), F(1, 2)),
]


@pytest.mark.parametrize("name,goal,box,region,vmax", CASES, ids=[c[0] for c in CASES])
def test_near_tight_true_claim_is_proved_and_rechecked(name, goal, box, region, vmax):
    ob = obligation(goal, (x, y), box, vmax + M + (F(1, 10**12) if name == "disc_linear" else 0), region, oid=name)
    r = prove(ob, VerifierOptions(time_limit_s=30))
    assert r.status == "PROVED", (name, r.reason)
    ok, details = recheck_certificate(ob, r.certificate)
    assert ok, details["failures"]


@pytest.mark.parametrize("name,goal,box,region,vmax", CASES, ids=[c[0] for c in CASES])
def test_false_claim_is_refuted_with_confirmed_point(name, goal, box, region, vmax):
    ob = obligation(goal, (x, y), box, vmax - M - (F(1, 10**12) if name == "disc_linear" else 0), region, oid=name)
    r = prove(ob, VerifierOptions(time_limit_s=30))
    assert r.status == "REFUTED", (name, r.reason)
    assert confirm_counterexample(ob, r.counterexample)


def test_exactly_tight_claim_is_never_proved_by_budget():
    # max of x/10 over [0, 1] is exactly 1/10, attained at x = 1: outward rounding cannot close the
    # box containing x = 1, so the answer must be UNKNOWN (not PROVED, not REFUTED)
    ob = obligation(x * sp.Rational(1, 10), (x, y), box_of((x, y), 0, 1), F(1, 10))
    r = prove(ob, VerifierOptions(max_boxes=2000))
    assert r.status == "UNKNOWN" and r.reason
    r = prove(ob, VerifierOptions(time_limit_s=0.0))
    assert r.status == "UNKNOWN"


def test_min_width_gives_unknown():
    ob = obligation(x * sp.Rational(1, 10), (x, y), box_of((x, y), 0, 1), F(1, 10))
    r = prove(ob, VerifierOptions(min_width=1e-3))
    assert r.status == "UNKNOWN" and "width" in r.reason


def test_domain_violation_is_never_proved():
    ob = obligation(sp.sqrt(x), (x, y), B11, F(10))
    assert prove(ob, VerifierOptions(max_boxes=5000)).status != "PROVED"
    ob = obligation(sp.log(x) * 0 + 1 / x, (x, y), B11, F(10**9))
    assert prove(ob, VerifierOptions(max_boxes=5000)).status != "PROVED"


def test_empty_region():
    ob = obligation(x, (x, y), B11, F(-100), (Constraint(x ** 2 + y ** 2, hi=F(-1)),))
    r = prove(ob)
    assert r.status == "PROVED" and set(leaf_tests(r.certificate).tolist()) == {1}
    assert recheck_certificate(ob, r.certificate)[0]
    s = sup(obligation(x, (x, y), B11, None, (Constraint(x ** 2 + y ** 2, hi=F(-1)),)), 1e-3)
    assert s.empty and s.witness is None


@pytest.mark.parametrize("goal,box,region,true_sup", [
    (x * (1 - x) + 0 * y, box_of((x, y), 0, 1), (), 0.25),
    (sp.sin(x) * sp.cos(y), box_of((x, y), -2, 2), (), 1.0),
    (x - y, B11, (Constraint(x ** 2 + 4 * y ** 2, hi=1),), math.sqrt(1.25)),
])
def test_sup_brackets_known_value(goal, box, region, true_sup):
    ob = obligation(goal, (x, y), box, None, region)
    s = sup(ob, 1e-5)
    assert s.converged and s.lower <= true_sup <= s.upper and s.upper - s.lower <= 1e-5
    assert confirm_counterexample(ob.with_bound(F(s.lower) - F(1, 10**9)), s.witness)
    assert recheck_certificate(ob.with_bound(F(s.upper)), s.certificate)[0]


def test_neural_sup_then_prove_and_refute():
    rng = np.random.default_rng(5)
    nf = random_mlp("V_S1", (x, y), (6, 6), rng)
    g = nf.gradient()
    lie = g[0] * (-y) + g[1] * (x - sp.Rational(5, 4) * (1 - x ** 2) * y)
    ob = obligation(lie, (x, y), B11, None, (Constraint(nf.applied(), hi=F(1, 2)),), {"V_S1": nf})
    s = sup(ob, 1e-4)
    assert s.converged
    r = prove(ob.with_bound(F(s.upper)))
    assert r.status == "PROVED"
    assert recheck_certificate(ob.with_bound(F(s.upper)), r.certificate)[0]
    bad = ob.with_bound(F(s.lower) - F(1, 10**6))
    r = prove(bad)
    assert r.status == "REFUTED" and confirm_counterexample(bad, r.counterexample)


def test_level_helpers_on_quadratic():
    V = x ** 2 + y ** 2
    lie = sp.expand(2 * x * (-x + x ** 3) + 2 * y * (-y))     # >= 0 first at (+-1, 0): V = 1
    box = box_of((x, y), -2, 2)
    lev = inf_level_violating(V, lie, (x, y), box, {}, F(1, 100), F(1, 10**4), tol=1e-4)
    assert lev.lower <= 1.0 and lev.lower > 1.0 - 1e-3 and lev.upper >= lev.lower
    b = min_on_box_boundary(V, (x, y), box_of((x, y), -2, 2) | {y: (F(-1), F(1))}, {}, tol=1e-6)
    assert b.lower <= 1.0 <= b.upper + 1e-12 and b.upper - b.lower <= 1e-5


def test_min_value_and_nonempty_sublevel():
    from cvnl_lang.verify.builtin import min_value
    V = (x - sp.Rational(1, 3)) ** 2 + y ** 2 + sp.Rational(1, 5)
    r = min_value(V, (x, y), B11, {}, tol=1e-6)
    assert r.lower <= 0.2 <= r.upper and r.upper - r.lower <= 1e-6 and r.witness is not None
    assert r.upper < 0.21            # so {V <= 0.21} is certified non-empty by the witness


def test_prove_many_and_sup_many_in_processes():
    from cvnl_lang.verify.builtin import prove_many, sup_many
    obs = [obligation(x ** 2 + y ** 2 - x * y, (x, y), B11, F(3) + k * M, oid=f"m{k}") for k in (1, 2)]
    obs.append(obligation(x ** 2 + y ** 2 - x * y, (x, y), B11, F(2), oid="m3"))
    res = prove_many(obs, jobs=2)
    assert [r.status for r in res] == ["PROVED", "PROVED", "REFUTED"]
    sres = sup_many([obligation(x * (1 - x) + 0 * y, (x, y), box_of((x, y), 0, 1), None)] * 2, 1e-4, jobs=2)
    assert all(s.lower <= 0.25 <= s.upper for s in sres)


def test_unsupported_expression_is_reported():
    from cvnl_lang.verify.builtin import UnsupportedExpression
    with pytest.raises(UnsupportedExpression):
        prove(obligation(sp.gamma(x), (x, y), B11, F(1)))
    with pytest.raises(UnsupportedExpression):
        prove(obligation(x + sp.Symbol("S9.z", real=True), (x, y), B11, F(1)))


def test_witness_screen_agrees_with_rigorous_point_enclosures():
    """The plain-float screen that picks witness candidates in sup must compute the same function
    as the outward-rounded point enclosures (a wrong op would only cost witness quality, so check
    it directly): every op the program compiles, a neural value and its gradient."""
    import torch

    from cvnl_lang.verify.builtin.evaluator import Evaluator
    rng = np.random.default_rng(11)
    nf = random_mlp("V_S1", (x, y), (5, 4), rng)
    g = nf.gradient()
    goal = (sp.sin(x) * sp.cos(y) + sp.exp(x / 3) - sp.log(2 + y) + sp.sqrt(2 + x) + sp.tanh(x * y)
            + sp.Abs(x - y) + sp.tan(x / 4) + 1 / (3 + x) + x ** 3 * y ** 2 - nf.applied() + g[0] * y + g[1])
    ob = obligation(goal, (x, y), B11, None, (Constraint(x ** 2 + y, lo=F(-1, 2), hi=F(3, 2)),), {"V_S1": nf})
    ev = Evaluator(ob)
    pts = torch.tensor(rng.uniform(-1, 1, size=(500, 2)))
    approx, seems = ev.screen(pts)
    (lo, hi), feas = ev.point_values(pts)
    assert torch.all((approx >= lo - 1e-12) & (approx <= hi + 1e-12))
    assert torch.all(seems | ~feas) and seems.sum() > 100   # rigorously feasible points pass the screen
