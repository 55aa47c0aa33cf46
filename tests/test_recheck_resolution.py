"""The arb re-check at the limit of float resolution: a statement the built-in verifier proves,
true by less than a float64 ulp of its bound (sin x <= 1 + 1e-17), re-checks; the same
certificate re-labelled with a bound false by 1e-12 is rejected. Bounds beyond the float range
give an answer, never an OverflowError."""
from __future__ import annotations

import copy
from fractions import Fraction as F

import pytest
import sympy as sp

from cvnl_lang.verify.arb import recheck_certificate
from cvnl_lang.verify.builtin import VerifierOptions, prove
from test_verifier_helpers import box_of, obligation

x, y = sp.symbols("S1.x1 S1.x2", real=True)
TINY, MARGIN = F(1, 10**17), F(1, 10**12)


def _box(lo, hi):
    return {x: (F(lo), F(hi)), y: (F(-1), F(1))}


# (name, goal, box, the goal's exact maximum over the box)
CASES = [
    ("sin", sp.sin(x), box_of((x, y), -4, 4), F(1)),
    ("abs", sp.Abs(x), box_of((x, y), -1, 1), F(1)),
    ("neg_sqrt", -sp.sqrt(x), _box(0, 1), F(0)),
    ("log", sp.log(x), _box(F(1, 10**300), 1), F(0)),
]


def _proved(name, goal, box, bound):
    ob = obligation(goal, (x, y), box, bound, oid=name)
    r = prove(ob, VerifierOptions(time_limit_s=20))
    assert r.status == "PROVED", (name, r.reason)
    return ob, r.certificate


@pytest.mark.parametrize("name,goal,box,vmax", CASES, ids=[c[0] for c in CASES])
def test_true_by_less_than_float_resolution_rechecks(name, goal, box, vmax):
    bound = vmax + (TINY if vmax else MARGIN)
    ob, cert = _proved(name, goal, box, bound)
    ok, details = recheck_certificate(ob, cert)
    assert ok, details["failures"]


@pytest.mark.parametrize("name,goal,box,vmax", CASES, ids=[c[0] for c in CASES])
def test_same_leaves_with_a_bound_false_by_1e12_are_rejected(name, goal, box, vmax):
    ob, cert = _proved(name, goal, box, vmax + (TINY if vmax else MARGIN))
    false_bound = vmax - MARGIN
    forged = copy.deepcopy(cert)
    forged["bound"] = f"{false_bound.numerator}/{false_bound.denominator}"
    ok, details = recheck_certificate(obligation(goal, (x, y), box, false_bound, oid=name), forged)
    assert not ok and any("fails its test" in f for f in details["failures"]), details


@pytest.mark.parametrize("bound,status", [(F(10) ** 400, "PROVED"), (-F(10) ** 400, "REFUTED")])
def test_bound_beyond_the_float_range_is_decided_not_an_overflow(bound, status):
    ob = obligation(x * x, (x, y), box_of((x, y), -1, 1), bound, oid="huge")
    r = prove(ob, VerifierOptions(time_limit_s=5))
    assert r.status == status
    if status == "PROVED":
        ok, details = recheck_certificate(ob, r.certificate)
        assert ok, details["failures"]
