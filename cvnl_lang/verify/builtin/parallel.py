"""Parallel verification across obligations with a process pool (one torch thread each)."""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

from .search import VerifierOptions, prove, sup


def _oblog(ob, t0, res):
    import os, time
    f = os.environ.get("CVNL_OBLOG")
    if f:
        with open(f, "a") as fh:
            fh.write(f"{ob.id}\t{ob.kind}\t{time.process_time() - t0:.3f}\t{getattr(res, 'boxes_processed', '')}\n")


def _prove_one(args):
    import time
    ob, options = args
    t0 = time.process_time()
    r = prove(ob, options)
    _oblog(ob, t0, r)
    return r


def _sup_one(args):
    import time
    ob, tol, options = args
    t0 = time.process_time()
    r = sup(ob, tol, options)
    _oblog(ob, t0, r)
    return r


def prove_many(obs, jobs: int = 1, options: VerifierOptions | None = None):
    """prove() for each obligation, in order; ``jobs`` worker processes (1 = in this process)."""
    obs = list(obs)
    if jobs <= 1 or len(obs) <= 1:
        return [prove(o, options) for o in obs]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(_prove_one, [(o, options) for o in obs]))


def sup_many(obs, tol: float, jobs: int = 1, options: VerifierOptions | None = None):
    obs = list(obs)
    if jobs <= 1 or len(obs) <= 1:
        return [sup(o, tol, options) for o in obs]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(_sup_one, [(o, tol, options) for o in obs]))


def _one_thread_ready() -> int:
    import torch
    torch.set_num_threads(1)
    return 0


class WorkerPool:
    """A process pool kept for a whole run (one torch thread per worker), so the many small
    batches of a pipeline do not each pay for new processes.

    The workers are forked once, up front, from the thread that creates the pool: forking later,
    while the pipeline's worker threads hold interpreter-level locks, could leave a child blocked."""

    def __init__(self, jobs: int):
        import multiprocessing
        self.jobs = int(jobs)
        self._pool = ProcessPoolExecutor(max_workers=self.jobs, mp_context=multiprocessing.get_context("fork"))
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
        self._pool.shutdown(wait=True, cancel_futures=True)
