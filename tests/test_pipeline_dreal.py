"""The solver = dreal path, driven by recorded dReal outputs (dReal cannot be installed here)."""
from fractions import Fraction

import pytest
import sympy as sp

from cvnl_lang.compiler.obligation import Constraint, Obligation
from cvnl_lang.diagnostics import ToolMissing
from cvnl_lang.verify.verifiers.dreal import DrealVerifier
from cvnl_lang.verify.runners import Answer

X = sp.Symbol("A.x", real=True)
OB = Obligation("toy.sup", "box", (X,), {X: (Fraction(-1), Fraction(1))}, (Constraint(X, None, Fraction(1, 2)),),
                X * X, None)


def test_missing_dreal_is_a_tool_diagnostic():
    class Absent:
        def available(self):
            return False
    with pytest.raises(ToolMissing) as e:
        DrealVerifier(runner=Absent())
    assert "CVNL_DREAL" in e.value.diagnostics[0].hint


def test_delta_sat_is_never_a_proof():
    class AlwaysDeltaSat:
        def available(self):
            return True

        def run(self, path, timeout):
            return Answer("DELTA_SAT", box={"A.x": ("0.9", "1")})
    v = DrealVerifier(runner=AlwaysDeltaSat(), max_calls=6)
    assert v.prove(OB.with_bound(Fraction(2))).status == "UNKNOWN"
    assert v.sup(OB, 1e-3).upper == float("inf")


def test_sup_by_bisection_proves_only_on_unsat():
    class Threshold:
        """unsat iff the file's bound is >= 1 (the true sup of x*x on [-1, 1/2])."""
        def __init__(self):
            self.calls = 0

        def available(self):
            return True

        def run(self, path, timeout):
            self.calls += 1
            return Answer("PROVED") if self.bound >= 1 else Answer("DELTA_SAT")
    runner = Threshold()
    v = DrealVerifier(runner=runner, max_calls=40)
    real_decide = v._decide

    def decide(ob):
        runner.bound = float(ob.bound)
        return real_decide(ob)
    v._decide = decide
    res = v.sup(OB, 1e-3)
    assert 1 <= res.upper <= 1 + 2e-3
    assert res.lower is None   # dReal certifies no lower bound
