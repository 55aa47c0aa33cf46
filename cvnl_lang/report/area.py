"""Certified area, the scale-free measure of table1.md: the area (in the box) of each
subsystem's sublevel set {x in box : V(x) <= level}, counted on a regular grid (default
1001 x 2201 points for a 2-D box, as in the reference measurements). A measurement for the
report, not part of any proof."""
from __future__ import annotations

import hashlib
import os
import threading
from collections import OrderedDict

import numpy as np
import torch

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
    """Equal for twins (subsystems equal up to names, vdp10's S4/S9 and S5/S6): their grids are
    the same numbers, computed once."""
    from cvnl_lang.verify.pipeline.twins import canonical_key
    box = {s: (st.lo, st.hi) for s, st in zip(cand.symbols, sub.states)}  # the digest uses their text
    canon = canonical_key(Obligation("area", "box", tuple(cand.symbols), box, (), cand.V, None,
                                     functions=cand.functions))
    h = hashlib.sha256()
    h.update(repr(tuple(shape)).encode())
    if canon is not None:
        h.update(canon.encode())
        return h.hexdigest()
    h.update(str(cand.V).encode())
    h.update(repr([(str(s), st.lo, st.hi) for s, st in zip(cand.symbols, sub.states)]).encode())
    for name, fn in sorted(cand.functions.items()):
        h.update(f"{name}:{fn.digest()}".encode())
    return h.hexdigest()


# Networks are evaluated on the grid in float32 (half the time of float64); a grid point whose
# float32 value lies within BAND of a level is re-evaluated in float64 before it is counted, so
# the counts are those of a float64 evaluation. BAND is SAFETY x the largest float32/float64
# difference seen on a sample of the grid (plus a relative floor).
SAFETY = 16.0
SAMPLE = 4096


class _Grid:
    def __init__(self, V, vol, axes, comp=None, band=0.0):
        self.V, self.vol, self.axes, self.comp, self.band = V, vol, axes, comp, band

    def __iter__(self):  # (V, vol, axes), as the plots unpack it
        return iter((self.V, self.vol, self.axes))

    @property
    def nbytes(self) -> int:
        return self.V.nbytes

    def points(self, flat: np.ndarray) -> np.ndarray:
        idx = np.unravel_index(flat, tuple(len(a) for a in self.axes))
        return np.stack([a[i] for a, i in zip(self.axes, idx)], axis=1)

    def count_below(self, level: float) -> int:
        """Grid points with V <= level, as a float64 evaluation counts them."""
        if self.comp is None:
            return int(np.count_nonzero(self.V <= level))
        # float32 arithmetic is enough here: the level's own float32 rounding and that of the
        # difference are far below the band's relative floor
        V, L = self.V, np.float32(level)
        near = np.abs(V - L) <= np.float32(self.band)
        far = int(np.count_nonzero((V <= L) & ~near))
        flat = np.flatnonzero(near)
        if flat.size == 0:
            return far
        exact = np.concatenate([self.comp.evaluate(self.points(flat[i:i + 200_000]))[0]
                                for i in range(0, flat.size, 200_000)])
        return far + int(np.count_nonzero(exact <= level))


_lock = threading.Lock()
_pending: dict[str, threading.Event] = {}   # grids being computed (by the prefetch thread, say)


def _grid_values(cand, sub, shape) -> _Grid:
    key = _content_key(cand, sub, shape)
    while True:
        with _lock:
            hit = _cache.get(key)
            if hit is not None:
                _cache.move_to_end(key)
                return hit
            waiting = _pending.get(key)
            if waiting is None:
                mine = _pending[key] = threading.Event()
                break
        waiting.wait()  # another thread computes this grid: use its result
    try:
        hit = _compute_grid(cand, sub, shape)
        _insert(key, hit)
        return hit
    finally:
        with _lock:
            _pending.pop(key, None)
        mine.set()


def _insert(key: str, grid: _Grid) -> None:
    global _cached_bytes
    with _lock:
        _cache[key] = grid
        _cached_bytes += grid.nbytes
        while _cached_bytes > CACHE_BYTES and len(_cache) > 1:
            _k, old = _cache.popitem(last=False)
            _cached_bytes -= old.nbytes


def prefetch(items, shape=DEFAULT_GRID) -> threading.Thread | None:
    """Compute the grids of [(candidate, subsystem)] in a background thread at the lowest CPU
    priority (Linux: per thread), so they fill the cores the verifier leaves idle and are ready
    when the report measures areas. Grids depend on the candidate only, never on levels. Nothing
    is started when they would take more than half the cache (they would evict each other)."""
    if not items or len(items) * 4 * int(np.prod(shape)) > CACHE_BYTES // 2:  # float32 values
        return None
    def work():
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        except (AttributeError, OSError):
            pass  # not Linux: an ordinary thread
        for cand, sub in items:
            try:
                _grid_values(cand, sub, shape)
            except Exception:  # noqa: BLE001 - the report recomputes (and reports) it in the foreground
                return
    t = threading.Thread(target=work, name="area-prefetch", daemon=True)
    t.start()
    return t


def _compute_grid(cand, sub, shape) -> _Grid:
    n = len(sub.states)
    side = shape if len(shape) == n else tuple([int(round((shape[0] * shape[-1]) ** (1 / n)))] * n)
    axes = [np.linspace(float(st.lo), float(st.hi), k) for st, k in zip(sub.states, side)]
    mesh = np.meshgrid(*axes, indexing="ij")
    X = np.stack([m.ravel() for m in mesh], axis=1)
    ob = Obligation("area", "box", tuple(cand.symbols), {}, (), cand.V, None, functions=cand.functions)
    comp = _Compiled(ob)
    vol = float(np.prod([float(st.hi) - float(st.lo) for st in sub.states]))
    if cand.functions:
        V = np.concatenate([comp.evaluate(X[i:i + 500_000], mlp_dtype=torch.float32)[0].astype(np.float32)
                            for i in range(0, X.shape[0], 500_000)])
        sample = np.linspace(0, X.shape[0] - 1, min(SAMPLE, X.shape[0])).astype(np.int64)
        exact = comp.evaluate(X[sample])[0]
        err = float(np.max(np.abs(exact - V[sample].astype(np.float64))))
        band = SAFETY * err + 1e-6 * (1.0 + float(np.max(np.abs(exact))))
        return _Grid(V, vol, axes, comp, band)
    return _Grid(comp.evaluate(X)[0], vol, axes)


def sublevel_area(cand, sub, level, shape=DEFAULT_GRID) -> float:
    if level is None:
        return 0.0
    grid = _grid_values(cand, sub, shape)
    return grid.vol * float(grid.count_below(float(level))) / grid.V.shape[0]


def area_table(ctx, kind: str, levels: dict, shape=DEFAULT_GRID) -> dict[str, float]:
    return {n: sublevel_area(ctx.candidates[kind][n], ctx.ir.subsystem(n), levels.get(n), shape) for n in levels}


def total_area(ctx, kind: str, levels: dict, shape=DEFAULT_GRID) -> float:
    return sum(area_table(ctx, kind, levels, shape).values())
