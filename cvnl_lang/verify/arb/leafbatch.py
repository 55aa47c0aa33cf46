"""The test of many leaves of one certificate at once (one test, one compiled expression).

Leaves are evaluated BATCH at a time (``compiled``). A leaf whose batch enclosure is too loose to
close its test is bisected (its longest edge, as the scalar fallback splits) and its halves join
the next round; it passes when every piece passes the same test, spending at most SPLIT_BUDGET
piece evaluations. The pieces cover the leaf exactly ([a, mid] and [mid, b] for a float a < mid < b),
so the claim shown is the leaf's own. Leaves not closed this way are reported as open: the
caller re-checks them with the scalar evaluator.
"""
from __future__ import annotations

import numpy as np

from .compiled import Program, exact_ball, passes

BATCH = 256
SPLIT_BUDGET = 15   # a bisection tree of depth 3; about the cost of one scalar evaluation


def closed_leaves(ob, boxes: np.ndarray, t: int, bound) -> np.ndarray:
    """Which leaves (rows of ``boxes``: lo_1, hi_1, lo_2, hi_2, ...) pass test ``t``: 0 the goal
    <= ``bound``, k >= 1 region constraint k-1 excluded; False where not shown here."""
    L = len(boxes)
    if not 0 <= t <= len(ob.region) or (t == 0 and bound is None) or L == 0:
        return np.zeros(L, dtype=bool)
    expr, constraint = (ob.goal, None) if t == 0 else (ob.region[t - 1].expr, ob.region[t - 1])
    program = Program(expr, ob.variables, ob.functions)
    bound_arb = exact_ball(bound) if t == 0 else None
    open_leaf = np.zeros(L, dtype=bool)
    spent = np.ones(L, dtype=np.int64)
    owner = np.arange(L)
    lo, hi = boxes[:, 0::2].astype(np.float64), boxes[:, 1::2].astype(np.float64)
    while len(owner):
        ok = np.empty(len(owner), dtype=bool)
        for i in range(0, len(owner), BATCH):
            ok[i:i + BATCH] = passes(program, lo[i:i + BATCH], hi[i:i + BATCH], constraint, bound_arb)
        bad = np.flatnonzero(~ok & ~open_leaf[owner])
        owner, lo, hi = owner[bad], lo[bad], hi[bad]
        d = np.argmax(hi - lo, axis=1)
        rows = np.arange(len(owner))
        mid = (lo[rows, d] + hi[rows, d]) * 0.5
        pieces = np.bincount(owner, minlength=L)[owner]
        splittable = (lo[rows, d] < mid) & (mid < hi[rows, d]) & (spent[owner] + 2 * pieces <= SPLIT_BUDGET)
        open_leaf[owner[~splittable]] = True
        keep = np.flatnonzero(splittable & ~open_leaf[owner])
        owner, lo, hi, d, mid = owner[keep], lo[keep], hi[keep], d[keep], mid[keep]
        np.add.at(spent, owner, 2)
        rows = np.arange(len(owner))
        hi1, lo2 = hi.copy(), lo.copy()
        hi1[rows, d] = mid
        lo2[rows, d] = mid
        owner = np.concatenate([owner, owner])
        lo, hi = np.concatenate([lo, lo2]), np.concatenate([hi1, hi])
    return ~open_leaf
