"""The verifier contract (verify/contract.py): the three verifiers implement all of it, statuses
serialise as the plain strings certificates and the checker use, and a partial verifier is refused."""
from __future__ import annotations

import json
import math
import pickle
from fractions import Fraction

import pytest
import sympy as sp

from cvnl_lang.compiler.obligation import Constraint, Obligation
from cvnl_lang.verify.answers.entry import Entry
from cvnl_lang.verify.answers.ledger import Ledger
from cvnl_lang.verify.contract import (Answer, Executor, ProofResult, SerialVerifier, Status, SupResult, Verifier,
                                       require_verifier)
from cvnl_lang.verify.runners import Answer as RunnerAnswer
from cvnl_lang.verify.verifiers.builtin import BuiltinVerifier
from cvnl_lang.verify.verifiers.dreal import DrealVerifier
from cvnl_lang.verify.verifiers.numeric import NumericVerifier

X = sp.Symbol("A.x", real=True)
# sup of x^2 over [-1, 1/2] is 1 (at x = -1)
SQUARE = Obligation("toy.sup", "box", (X,), {X: (Fraction(-1), Fraction(1))}, (Constraint(X, None, Fraction(1, 2)),),
                    X * X, None)
LINEAR = Obligation("toy.lin", "box", (X,), {X: (Fraction(-1), Fraction(1))}, (), 3 * X, None)
NOWHERE = Obligation("toy.empty", "box", (X,), {X: (Fraction(-1), Fraction(1))}, (Constraint(X * X, Fraction(2), None),),
                     X, None)
MEMBERS = ("name", "parallel", "start", "close", "sup", "sup_many", "prove", "prove_many")


class ThresholdDreal:
    """A recorded-dReal stand-in: unsat (proved) iff the obligation's bound (set by ``dreal()``
    before each file is run) is >= 1, else delta-sat."""

    def available(self):
        return True

    def run(self, path, timeout):
        return RunnerAnswer("PROVED") if self.bound >= 1 else RunnerAnswer("DELTA_SAT", box={"A.x": ("-1", "-0.99")})


def dreal():
    runner = ThresholdDreal()
    v = DrealVerifier(runner=runner, max_calls=40)
    decide = v._decide

    def with_bound(ob):
        runner.bound = float(ob.bound)
        return decide(ob)
    v._decide = with_bound
    return v


@pytest.fixture(params=["builtin", "numeric", "dreal"])
def verifier(request):
    v = {"builtin": lambda: BuiltinVerifier(30.0), "numeric": lambda: NumericVerifier(2000), "dreal": dreal}[request.param]()
    v.start()
    yield v
    v.close()


def test_every_verifier_is_a_verifier(verifier):
    assert isinstance(verifier, Verifier)
    require_verifier(verifier)
    for m in MEMBERS:
        assert hasattr(verifier, m), m
    assert isinstance(verifier.name, str) and verifier.name
    assert isinstance(verifier.parallel, int) and verifier.parallel >= 1


def test_sup_and_sup_many_give_sup_results_in_order(verifier):
    one = verifier.sup(SQUARE, 1e-3)
    assert isinstance(one, SupResult) and not one.empty
    assert 1 - 1e-3 <= one.upper <= 1 + 3e-3
    assert one.lower is None or one.lower <= 1 + 1e-9
    many = verifier.sup_many([LINEAR, SQUARE], 1e-3)
    assert all(isinstance(r, SupResult) for r in many)
    assert 3 - 1e-3 <= many[0].upper <= 3 + 3e-3 and 1 - 1e-3 <= many[1].upper <= 1 + 3e-3


def test_prove_and_prove_many(verifier):
    holds, fails = SQUARE.with_bound(Fraction(2)), SQUARE.with_bound(Fraction(1, 2))
    if isinstance(verifier, NumericVerifier):   # an estimate proves nothing: it says so
        with pytest.raises(NotImplementedError, match="cannot prove"):
            verifier.prove(holds)
        with pytest.raises(NotImplementedError):
            verifier.prove_many([holds, fails], max_boxes=100)
        return
    r = verifier.prove(holds)
    assert isinstance(r, ProofResult) and r.status is Status.PROVED
    results = verifier.prove_many([holds, fails], max_boxes=100_000)
    assert [type(x) for x in results] == [ProofResult, ProofResult]
    assert results[0].status is Status.PROVED
    if isinstance(verifier, DrealVerifier):   # delta-sat is a candidate only: never REFUTED
        assert results[1].status is Status.UNKNOWN and "DELTA_SAT" in results[1].reason
    else:
        assert results[1].status is Status.REFUTED and results[1].counterexample


def test_builtin_results_are_the_contracts():
    v = BuiltinVerifier(30.0)
    r = v.sup(NOWHERE, 1e-3)
    assert r.empty and r.lower is None
    cert = v.sup(SQUARE, 1e-3).certificate
    assert cert["obligation"] == "toy.sup" and "leaves" in cert
    proof = v.prove(SQUARE.with_bound(Fraction(2)))
    assert proof.certificate is not None and proof.leaves > 0


def test_statuses_serialise_as_their_names():
    for member in list(Status) + list(Answer):
        text = member.value
        assert member.name == text
        assert member == text and hash(member) == hash(text) and {text: 1}[member] == 1
        assert str(member) == text and f"{member}" == text and "%s" % member == text
        assert json.dumps(member) == json.dumps(text) and json.dumps({"a": member}, indent=1) == json.dumps({"a": text}, indent=1)
        assert pickle.loads(pickle.dumps(member)) is member
    e = Entry("q", "box", True, Answer.BOUNDED, "1/2", None, 0.0, 3, None)
    plain = Entry("q", "box", True, "BOUNDED", "1/2", None, 0.0, 3, None)
    assert json.dumps(e.to_json()) == json.dumps(plain.to_json())
    assert RunnerAnswer("DELTA_SAT").kind is Status.DELTA_SAT and RunnerAnswer(Status.PROVED).kind == "PROVED"
    with pytest.raises(ValueError):
        RunnerAnswer("MAYBE")


def test_proof_results_hold_proof_statuses_only():
    assert ProofResult("UNKNOWN", reason="budget").status is Status.UNKNOWN
    for bad in ("BOUNDED", "TIMEOUT", "DELTA_SAT"):
        with pytest.raises(ValueError):
            ProofResult(bad)
    assert Answer.of_proof(Status.REFUTED) is Answer.REFUTED
    assert SupResult(1.0, -math.inf).lower is None and SupResult(1.0, math.nan).lower is None


def test_a_verifier_missing_a_method_is_refused():
    class OnlySup:
        name = "partial"
        parallel = 1

        def sup(self, ob, tol):
            return SupResult(1.0)

        def prove(self, ob, max_boxes=None):
            return ProofResult(Status.UNKNOWN)

    assert not isinstance(OnlySup(), Verifier)
    with pytest.raises(TypeError, match="start, close, sup_many, prove_many"):
        Ledger(OnlySup())

    class Completed(SerialVerifier, OnlySup):
        pass
    assert isinstance(Completed(), Verifier)
    assert Ledger(Completed()).sup_many([SQUARE, LINEAR])[1].bound == "1"

    class NoProofs:
        def sup_many(self, obs, tol, options=None):
            return []
    assert not isinstance(NoProofs(), Executor)
    with pytest.raises(TypeError, match="prove_many"):
        BuiltinVerifier(executor=NoProofs())
