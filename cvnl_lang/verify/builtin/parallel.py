"""Parallel verification across obligations with a process pool (one torch thread each)."""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

from .search import VerifierOptions, prove, sup


def _prove_one(args):
    ob, options = args
    return prove(ob, options)


def _sup_one(args):
    ob, tol, options = args
    return sup(ob, tol, options)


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
