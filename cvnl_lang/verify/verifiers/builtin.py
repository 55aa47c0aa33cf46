"""The built-in branch and bound behind the verifier contract (``verify/contract.py``).

``BuiltinVerifier`` calls the sound branch and bound; its budget comes from the model's strategy
(per-obligation ``timeout``, ``max_boxes``). An exhausted budget gives UNKNOWN, never a proof.
The built-in verifier's own results (``builtin.SupResult``: lower -inf without a witness, boxes
processed, ...) become the contract's ``SupResult`` / ``ProofResult`` here, whichever process or
cluster computed them.

With ``jobs > 1`` the independent queries of a batch (``sup_many``/``prove_many``) and the
single queries issued from the pipeline's worker threads (``Ledger.map_threads``) run on one
process pool kept for the run; a query from the main thread alone runs in this process.
"""
from __future__ import annotations

import threading
from dataclasses import replace

from cvnl_lang.verify.bnb_format import leaf_count
from cvnl_lang.verify.contract import Executor, ProofResult, SupResult


def _leaves(res) -> int:
    """Leaf boxes behind a built-in answer: its certificate's, else the boxes its search processed."""
    cert = res.certificate
    if isinstance(cert, dict) and "leaves" in cert:
        return leaf_count(cert)
    return int(res.leaves or res.boxes_processed or 0)


def sup_result(res) -> SupResult:
    """A ``builtin.SupResult`` as the contract's."""
    return SupResult(upper=res.upper, lower=res.lower, empty=res.empty, certificate=res.certificate,
                     leaves=_leaves(res))


def proof_result(res) -> ProofResult:
    """A ``builtin.ProofResult`` as the contract's."""
    return ProofResult(res.status, counterexample=res.counterexample, reason=res.reason,
                       certificate=res.certificate, leaves=_leaves(res))


class BuiltinVerifier:
    name = "builtin"

    def __init__(self, timeout_s: float = 60.0, max_boxes: int | None = None, jobs: int = 1, executor=None):
        from cvnl_lang.verify.builtin import VerifierOptions
        # jobs > 1: independent queries go to a pool of worker processes (one torch thread each);
        # executor: a contract.Executor (sup_many and prove_many with options), e.g. a Dask-backed one.
        if executor is not None and not isinstance(executor, Executor):
            raise TypeError(f"{type(executor).__name__} is not an Executor (cvnl_lang.verify.contract): "
                            "it needs sup_many(obs, tol, options) and prove_many(obs, options)")
        self.jobs, self.executor = int(jobs), executor
        self._pool = None
        self._pool_lock = threading.Lock()
        kw = {"time_limit_s": float(timeout_s)}
        if max_boxes is not None:
            kw["max_boxes"] = int(max_boxes)
        self.options = VerifierOptions(**kw)

    @property
    def parallel(self) -> int:
        """How many queries may usefully run at once (the pipeline sizes its thread pools by it)."""
        if self.executor is not None:
            return max(2, self.jobs)
        return self.jobs

    def pool(self):
        with self._pool_lock:
            if self._pool is None:
                from cvnl_lang.verify.builtin.parallel import WorkerPool
                self._pool = WorkerPool(self.jobs)
            return self._pool

    def start(self) -> None:
        """Fork the workers now (call from the main thread before any worker thread starts)."""
        if self.executor is None and self.jobs > 1:
            self.pool()

    def close(self) -> None:
        with self._pool_lock:
            if self._pool is not None:
                self._pool.close()
                self._pool = None

    def _off_main_thread(self) -> bool:
        return threading.current_thread() is not threading.main_thread()

    def sup(self, ob, tol) -> SupResult:
        return sup_result(self._sup(ob, tol))

    def _sup(self, ob, tol):
        if self.executor is not None and self._off_main_thread():
            return self.executor.sup_many([ob], tol, self.options)[0]
        if self.jobs > 1 and self._off_main_thread():
            return self.pool().sup(ob, tol, self.options)
        from cvnl_lang.verify.builtin import sup
        return sup(ob, tol, self.options)

    def sup_many(self, obs, tol) -> list[SupResult]:
        return [sup_result(r) for r in self._sup_many(obs, tol)]

    def _sup_many(self, obs, tol):
        if self.executor is not None:
            return self.executor.sup_many(obs, tol, self.options)
        from cvnl_lang.verify.builtin import sup
        if self.jobs <= 1 or len(obs) <= 1:
            return [sup(o, tol, self.options) for o in obs]
        return self.pool().sup_many(obs, tol, self.options)

    def _opts(self, max_boxes=None):
        if max_boxes is None:
            return self.options
        return replace(self.options, max_boxes=min(int(max_boxes), self.options.max_boxes))

    def prove_many(self, obs, max_boxes=None) -> list[ProofResult]:
        return [proof_result(r) for r in self._prove_many(obs, self._opts(max_boxes))]

    def _prove_many(self, obs, opts):
        if self.executor is not None:
            return self.executor.prove_many(obs, opts)
        from cvnl_lang.verify.builtin import prove
        if self.jobs <= 1 or len(obs) <= 1:
            return [prove(o, opts) for o in obs]
        return self.pool().prove_many(obs, opts)

    def prove(self, ob, max_boxes=None) -> ProofResult:
        return proof_result(self._prove(ob, self._opts(max_boxes)))

    def _prove(self, ob, opts):
        if self.executor is not None and self._off_main_thread():
            return self.executor.prove_many([ob], opts)[0]
        if self.jobs > 1 and self._off_main_thread():
            return self.pool().prove(ob, opts)
        from cvnl_lang.verify.builtin import prove
        return prove(ob, opts)


def verifier_for(strategy, override: str | None = None, timeout: float | None = None, jobs: int | None = None,
                 executor=None, fallback_jobs: int = 1):
    solver = override or strategy.solver
    t = timeout if timeout is not None else float(strategy.options.get("timeout", 60))
    if solver == "builtin":
        j = jobs if jobs is not None else int(strategy.options.get("jobs", fallback_jobs))
        return BuiltinVerifier(t, strategy.options.get("max_boxes"), jobs=j, executor=executor)
    if solver == "dreal":
        from cvnl_lang.verify.verifiers.dreal import DrealVerifier
        return DrealVerifier(timeout=t, delta=strategy.delta)
    raise ValueError(f"unknown solver {solver!r}")
