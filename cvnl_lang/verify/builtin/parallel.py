"""Parallel verification across obligations with a process pool (one torch thread each).

The workers end with their parent, however it ends, and a SIGTERM or Ctrl-C of the command kills
them at once (``cvnl_lang.process_pool``): what they were deciding is not cached yet, and the next
run decides it again."""
from __future__ import annotations

import os
import time

from cvnl_lang import interrupt
from cvnl_lang.process_pool import guarded_pool, kill_on_interrupt, killed_on_interrupt

from .search import VerifierOptions, prove, sup


# Profiling: with CVNL_OBLIGATION_LOG=FILE every worker appends one tab-separated line per decided
# obligation (id, kind, CPU seconds in the worker, boxes processed). The ledger's per-entry times are
# batch wall times shared out; this is what each obligation cost.
OBLIGATION_LOG = "CVNL_OBLIGATION_LOG"


def _log_cost(ob, cpu0: float, res) -> None:
    path = os.environ.get(OBLIGATION_LOG)
    if path:
        with open(path, "a") as fh:
            fh.write(f"{ob.id}\t{ob.kind}\t{time.process_time() - cpu0:.3f}\t{res.boxes_processed}\n")


def _prove_one(args):
    ob, options = args
    cpu0 = time.process_time()
    res = prove(ob, options)
    _log_cost(ob, cpu0, res)
    return res


def _sup_one(args):
    ob, tol, options = args
    cpu0 = time.process_time()
    res = sup(ob, tol, options)
    _log_cost(ob, cpu0, res)
    return res


def prove_many(obs, jobs: int = 1, options: VerifierOptions | None = None):
    """prove() for each obligation, in order; ``jobs`` worker processes (1 = in this process)."""
    obs = list(obs)
    if jobs <= 1 or len(obs) <= 1:
        return [prove(o, options) for o in obs]
    with killed_on_interrupt(guarded_pool(jobs)) as pool:
        return list(pool.map(_prove_one, [(o, options) for o in obs]))


def sup_many(obs, tol: float, jobs: int = 1, options: VerifierOptions | None = None):
    obs = list(obs)
    if jobs <= 1 or len(obs) <= 1:
        return [sup(o, tol, options) for o in obs]
    with killed_on_interrupt(guarded_pool(jobs)) as pool:
        return list(pool.map(_sup_one, [(o, tol, options) for o in obs]))


def _one_thread_ready() -> int:
    import torch
    torch.set_num_threads(1)
    return 0


class WorkerPool:
    """A process pool kept for a whole run (one torch thread per worker), so the many small
    batches of a pipeline do not each pay for new processes.

    The workers are forked once, up front, from the thread that creates the pool: forking later,
    while the pipeline's worker threads hold interpreter-level locks, could leave a child blocked.
    (That is the main thread, via ``BuiltinVerifier.start``, which also lets the kernel's
    parent-death signal guard them: see parent_watch.)"""

    def __init__(self, jobs: int):
        import multiprocessing
        self.jobs = int(jobs)
        self._pool = guarded_pool(self.jobs, multiprocessing.get_context("fork"))
        self._interrupt_token = kill_on_interrupt(self._pool)
        for f in [self._pool.submit(_one_thread_ready) for _ in range(self.jobs)]:
            f.result()

    def sup(self, ob, tol: float, options: VerifierOptions | None = None):
        return self._pool.submit(_sup_one, (ob, tol, options)).result()

    def prove(self, ob, options: VerifierOptions | None = None):
        return self._pool.submit(_prove_one, (ob, options)).result()

    def sup_many(self, obs, tol: float, options: VerifierOptions | None = None):
        return list(self._pool.map(_sup_one, [(o, tol, options) for o in obs]))

    def prove_many(self, obs, options: VerifierOptions | None = None):
        return list(self._pool.map(_prove_one, [(o, options) for o in obs]))

    def close(self) -> None:
        interrupt.forget(self._interrupt_token)
        self._pool.shutdown(wait=True, cancel_futures=True)
