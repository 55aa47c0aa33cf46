"""The pipeline's view of a verifier: ``sup(ob, tol)`` and ``prove(ob)``.

``BuiltinVerifier`` calls the sound branch and bound; its budget comes from the model's strategy
(per-obligation ``timeout``, ``max_boxes``). An exhausted budget gives UNKNOWN, never a proof.
"""
from __future__ import annotations

from dataclasses import replace


class BuiltinVerifier:
    name = "builtin"

    def __init__(self, timeout_s: float = 60.0, max_boxes: int | None = None, jobs: int = 1, executor=None):
        from cvnl_lang.verify.builtin import VerifierOptions
        # jobs > 1: independent queries go to a pool of worker processes (one torch thread each);
        # executor: any object with sup_many(obs, tol, options), e.g. a Dask-backed one.
        self.jobs, self.executor = int(jobs), executor
        kw = {"time_limit_s": float(timeout_s)}
        if max_boxes is not None:
            kw["max_boxes"] = int(max_boxes)
        self.options = VerifierOptions(**kw)

    def sup(self, ob, tol):
        from cvnl_lang.verify.builtin import sup
        return sup(ob, tol, self.options)

    def sup_many(self, obs, tol):
        if self.executor is not None:
            return self.executor.sup_many(obs, tol, self.options)
        from cvnl_lang.verify.builtin import sup, sup_many
        if self.jobs <= 1:
            return [sup(o, tol, self.options) for o in obs]
        return sup_many(obs, tol, min(self.jobs, len(obs)), self.options)

    def _opts(self, max_boxes=None):
        if max_boxes is None:
            return self.options
        return replace(self.options, max_boxes=min(int(max_boxes), self.options.max_boxes))

    def prove_many(self, obs, max_boxes=None):
        opts = self._opts(max_boxes)
        if self.executor is not None and hasattr(self.executor, "prove_many"):
            return self.executor.prove_many(obs, opts)
        from cvnl_lang.verify.builtin import prove, prove_many
        if self.jobs <= 1:
            return [prove(o, opts) for o in obs]
        return prove_many(obs, min(self.jobs, len(obs)), opts)

    def prove(self, ob, max_boxes=None):
        from cvnl_lang.verify.builtin import prove
        return prove(ob, self._opts(max_boxes))


def verifier_for(strategy, override: str | None = None, timeout: float | None = None, jobs: int | None = None,
                 executor=None):
    solver = override or strategy.solver
    t = timeout if timeout is not None else float(strategy.options.get("timeout", 60))
    if solver == "builtin":
        j = jobs if jobs is not None else int(strategy.options.get("jobs", 1))
        return BuiltinVerifier(t, strategy.options.get("max_boxes"), jobs=j, executor=executor)
    if solver == "dreal":
        from cvnl_lang.verify.pipeline.dreal_verifier import DrealVerifier
        return DrealVerifier(timeout=t, delta=strategy.delta)
    raise ValueError(f"unknown solver {solver!r}")
