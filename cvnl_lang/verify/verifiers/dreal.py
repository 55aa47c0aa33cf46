"""`solver = dreal`: the same steps, with dReal deciding every obligation from its emitted file.

dReal answers yes/no questions, so a sup is found as the paper's code did, by bisection over
the bound: only ``unsat`` (the negation has no solution) counts as a proof. ``delta-sat`` is a
candidate counterexample, never a proof or a refutation, so it only moves the bisection up and
the lower end of the bracket stays uncertified (``lower`` is None). The initial bracket comes from
the numeric estimate; the search widens the bound until dReal proves it or the budget ends.
"""
from __future__ import annotations

import math
import tempfile
from fractions import Fraction
from pathlib import Path

from cvnl_lang.diagnostics import Diagnostic, ToolMissing
from cvnl_lang.verify.contract import ProofResult, SerialVerifier, Status, SupResult
from cvnl_lang.verify.verifiers.numeric import NumericVerifier


class DrealVerifier(SerialVerifier):
    """One dReal process per question, one question at a time (``parallel`` 1); no certificates."""

    name = "dreal"

    def __init__(self, timeout: float = 60.0, delta: str = "1e-4", runner=None, max_calls: int = 24):
        from cvnl_lang.verify.runners import get_runner
        self.runner = runner or get_runner("dreal")
        if not self.runner.available():
            raise ToolMissing(Diagnostic(
                "E401", "solver = dreal, but no dReal was found",
                hint="put a `dreal` binary on PATH or set CVNL_DREAL to its path (dReal cannot be installed "
                     "from PyPI on these machines); or use solver = builtin"))
        self.timeout, self.delta, self.max_calls = float(timeout), delta, max_calls
        self.estimator = NumericVerifier(20_000)

    def _decide(self, ob) -> Status:
        from cvnl_lang.compiler.backends.smtlib.emit import obligation_to_smt
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / f"{ob.id}.smt2"
            path.write_text(obligation_to_smt(ob, "dreal"))
            return self.runner.run(path, self.timeout).kind

    def prove(self, ob, max_boxes=None) -> ProofResult:
        """max_boxes (the built-in verifier's box budget) does not apply: dReal has its timeout."""
        kind = self._decide(ob)
        if kind == Status.PROVED:
            return ProofResult(Status.PROVED)
        return ProofResult(Status.UNKNOWN, reason=f"dReal answered {kind}"
                           + (" (a candidate only)" if kind == Status.DELTA_SAT else ""))

    def sup(self, ob, tol) -> SupResult:
        est = self.estimator.sup(ob)
        if est.empty:
            start = 0.0
        else:
            start = est.upper
        step = max(tol, 1e-3 * max(1.0, abs(start)))
        lo, hi, calls = start, None, []
        b = start + step
        while hi is None and len(calls) < self.max_calls:   # widen until dReal proves a bound
            kind = self._decide(ob.with_bound(Fraction(b)))
            calls.append((b, kind))
            if kind == Status.PROVED:
                hi = b
            else:
                lo, step = b, step * 2
                b = b + step
        if hi is None:
            return SupResult(upper=math.inf)
        while hi - lo > tol and len(calls) < self.max_calls:  # then bisect: unsat moves the proved bound down
            mid = (lo + hi) / 2
            kind = self._decide(ob.with_bound(Fraction(mid)))
            calls.append((mid, kind))
            if kind == Status.PROVED:
                hi = mid
            else:
                lo = mid
        return SupResult(upper=hi)
