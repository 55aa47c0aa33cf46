"""The pipeline's view of a verifier: ``sup(ob, tol)`` and ``prove(ob)``.

``BuiltinVerifier`` calls the sound branch and bound; its budget comes from the model's strategy
(per-obligation ``timeout``, ``max_boxes``). An exhausted budget gives UNKNOWN, never a proof.
"""
from __future__ import annotations


class BuiltinVerifier:
    name = "builtin"

    def __init__(self, timeout_s: float = 60.0, max_boxes: int | None = None):
        from cvnl_lang.verify.builtin import VerifierOptions
        kw = {"time_limit_s": float(timeout_s)}
        if max_boxes is not None:
            kw["max_boxes"] = int(max_boxes)
        self.options = VerifierOptions(**kw)

    def sup(self, ob, tol):
        from cvnl_lang.verify.builtin import sup
        return sup(ob, tol, self.options)

    def prove(self, ob):
        from cvnl_lang.verify.builtin import prove
        return prove(ob, self.options)


def verifier_for(strategy, override: str | None = None, timeout: float | None = None):
    solver = override or strategy.solver
    t = timeout if timeout is not None else float(strategy.options.get("timeout", 60))
    if solver == "builtin":
        return BuiltinVerifier(t, strategy.options.get("max_boxes"))
    if solver == "dreal":
        from cvnl_lang.verify.pipeline.dreal_verifier import DrealVerifier
        return DrealVerifier(timeout=t, delta=strategy.delta)
    raise ValueError(f"unknown solver {solver!r}")
