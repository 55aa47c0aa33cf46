"""Certified area, the scale-free measure of table1.md: the area (in the box) of each
subsystem's sublevel set {x in box : V(x) <= level}, counted on a regular grid (default
1001 x 2201 points for a 2-D box, as in the reference measurements). A measurement for the
report, not part of any proof."""
from __future__ import annotations

import hashlib
from collections import OrderedDict

import numpy as np

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.verify.pipeline.numeric import _Compiled

DEFAULT_GRID = (1001, 2201)
# V on the grid, per candidate and grid: kept for reuse (several steps measure the same candidate),
# least recently used dropped first, so memory stays bounded on large networks (one 1001 x 2201
# grid is 17.6 MB). Keyed by content, never by object identity: one process may verify several
# models (benchmarks, tests), and a freed candidate's id can be reused by another.
CACHE_BYTES = 512 * 2 ** 20
_cache: OrderedDict = OrderedDict()
_cached_bytes = 0


def _content_key(cand, sub, shape) -> str:
    h = hashlib.sha256()
    h.update(str(cand.V).encode())
    h.update(repr([(str(s), st.lo, st.hi) for s, st in zip(cand.symbols, sub.states)]).encode())
    h.update(repr(tuple(shape)).encode())
    for name, fn in sorted(cand.functions.items()):
        h.update(name.encode())
        h.update(str(fn.activation).encode())
        for W, b in fn.layers:
            h.update(np.ascontiguousarray(W, dtype="<f8").tobytes())
            h.update(np.ascontiguousarray(b, dtype="<f8").tobytes())
    return h.hexdigest()


def _grid_values(cand, sub, shape) -> tuple[np.ndarray, float, list[np.ndarray]]:
    global _cached_bytes
    key = _content_key(cand, sub, shape)
    hit = _cache.get(key)
    if hit is not None:
        _cache.move_to_end(key)
        return hit
    n = len(sub.states)
    side = shape if len(shape) == n else tuple([int(round((shape[0] * shape[-1]) ** (1 / n)))] * n)
    axes = [np.linspace(float(st.lo), float(st.hi), k) for st, k in zip(sub.states, side)]
    mesh = np.meshgrid(*axes, indexing="ij")
    X = np.stack([m.ravel() for m in mesh], axis=1)
    ob = Obligation("area", "box", tuple(cand.symbols), {}, (), cand.V, None, functions=cand.functions)
    comp = _Compiled(ob)
    V = np.concatenate([comp.evaluate(X[i:i + 500_000])[0] for i in range(0, X.shape[0], 500_000)])
    vol = float(np.prod([float(st.hi) - float(st.lo) for st in sub.states]))
    hit = _cache[key] = (V, vol, axes)
    _cached_bytes += V.nbytes
    while _cached_bytes > CACHE_BYTES and len(_cache) > 1:
        _k, (old, _v, _a) = _cache.popitem(last=False)
        _cached_bytes -= old.nbytes
    return hit


def sublevel_area(cand, sub, level, shape=DEFAULT_GRID) -> float:
    if level is None:
        return 0.0
    V, vol, _axes = _grid_values(cand, sub, shape)
    return vol * float(np.count_nonzero(V <= float(level))) / V.shape[0]


def area_table(ctx, kind: str, levels: dict, shape=DEFAULT_GRID) -> dict[str, float]:
    return {n: sublevel_area(ctx.candidates[kind][n], ctx.ir.subsystem(n), levels.get(n), shape) for n in levels}


def total_area(ctx, kind: str, levels: dict, shape=DEFAULT_GRID) -> float:
    return sum(area_table(ctx, kind, levels, shape).values())
