"""Separable goals phi(x_i) * psi(x_j): detection, agreement with the generic 4-D search,
PROVED/REFUTED through factor bounds, and the arb re-check of product certificates."""
from __future__ import annotations

import json
from fractions import Fraction as F

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.compiler.obligation import Constraint
from cvnl_lang.verify.arb import recheck_certificate
from cvnl_lang.verify.builtin import VerifierOptions, prove, sup
from cvnl_lang.verify.builtin.separable import detect
from test_verifier_helpers import box_of, confirm_counterexample, obligation, random_mlp

a1, a2, b1, b2 = sp.symbols("S1.x1 S1.x2 S2.x1 S2.x2", real=True)
VARS = (a1, a2, b1, b2)


@pytest.fixture(scope="module")
def gain():
    rng = np.random.default_rng(3)
    nf1 = random_mlp("V_S1", (a1, a2), (6, 6), rng)
    nf2 = random_mlp("V_S2", (b1, b2), (6, 6), rng)
    goal = sp.Rational(-4, 100) * nf1.gradient()[1] * a1 * b2
    box = box_of(VARS, -2.5, 2.5)
    region = (Constraint(nf1.applied(), hi=F(1, 2)), Constraint(nf2.applied(), hi=F(1, 2)))
    return obligation(goal, VARS, box, None, region, {"V_S1": nf1, "V_S2": nf2}, oid="gain.S1.S2")


def test_detects_two_groups(gain):
    split = detect(gain)
    assert split is not None and len(split.groups) == 2 and split.constant == F(-4, 100)
    assert {g.variables for g in split.groups} == {(a1, a2), (b1, b2)}
    assert detect(obligation(a1 * b2 + a2, VARS, box_of(VARS, -1, 1), 0)) is None          # not a product
    coupled = obligation(a1 * b2, VARS, box_of(VARS, -1, 1), 0, (Constraint(a1 + b2, hi=1),))
    assert detect(coupled) is None                                                          # region couples them


def test_separable_sup_agrees_with_generic_search(gain):
    s = sup(gain, 1e-3)
    g = sup(gain, 1e-3, VerifierOptions(separable=False, time_limit_s=60))
    assert s.converged and g.converged
    assert s.lower <= g.upper and g.lower <= s.upper          # both bracket the same number
    assert s.upper - s.lower <= 1e-3
    assert confirm_counterexample(gain.with_bound(F(s.lower) - F(1, 10**9)), s.witness)
    ok, details = recheck_certificate(gain.with_bound(F(s.upper)), json.loads(json.dumps(s.certificate)))
    assert ok, details["failures"]


@pytest.mark.slow
def test_separable_prove_refute_and_tamper(gain):
    s = sup(gain, 1e-4)
    true_claim = gain.with_bound(F(s.upper) + F(1, 10**6))
    r = prove(true_claim)
    assert r.status == "PROVED"
    assert recheck_certificate(true_claim, r.certificate)[0]
    false_claim = gain.with_bound(F(s.lower) - F(1, 10**6))
    r = prove(false_claim)
    assert r.status == "REFUTED" and confirm_counterexample(false_claim, r.counterexample)
    bad = json.loads(json.dumps(s.certificate))
    bad["factors"][0]["upper"] = "0/1"
    bad["factors"][0]["sup_certificate"]["bound"] = "0/1"
    assert not recheck_certificate(gain.with_bound(F(s.upper)), bad)[0]
    bad = json.loads(json.dumps(s.certificate))
    bad["constant"] = "-1/100"
    assert not recheck_certificate(gain.with_bound(F(s.upper)), bad)[0]
