"""Certified area, the scale-free measure of table1.md: the area (in the box) of each
subsystem's sublevel set {x in box : V(x) <= level}, counted on a regular grid (default
1001 x 2201 points for a 2-D box, as in the reference measurements). A measurement for the
report, not part of any proof.

The values of V behind every measurement live here, cached: node grids (2-D, 1-D), cell-midpoint
grids (3-D) and Monte Carlo samples (higher dimensions). Which one a subsystem gets, and the exact
formulas for quadratic candidates, are in report/measure.py."""
from __future__ import annotations

import hashlib
import os
import threading
from collections import OrderedDict

import numpy as np
import torch

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.grid import BATCH, CompiledExpressions, compile_candidate, mesh_points

DEFAULT_GRID = (1001, 2201)
# V on the grid, per candidate and grid: kept for reuse (several steps measure the same candidate),
# least recently used dropped first, so memory stays bounded on large networks (one 1001 x 2201
# grid is 17.6 MB). Keyed by content, never by object identity: one process may verify several
# models (benchmarks, tests), and a freed candidate's id can be reused by another.
CACHE_BYTES = 512 * 2 ** 20
_cache: OrderedDict = OrderedDict()
_cached_bytes = 0
# Counts already made, by (grid content key, level): a run measures the same sets several times
# (the search's choice, the region, the report's rows), and on a network whose grids do not all
# fit in the cache each repeat would recompute a grid. A few bytes an entry, oldest dropped first.
COUNT_ENTRIES = 1 << 16
_counts: OrderedDict = OrderedDict()


def _content_key(cand, sub, shape) -> str:
    """Equal for twins (subsystems equal up to names, vdp10's S4/S9 and S5/S6): their grids are
    the same numbers, computed once."""
    from cvnl_lang.verify.answers.twins import canonical_key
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


# Networks are evaluated on the grid in float32 (cheaper than float64); a grid point whose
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
        return mesh_points(self.axes, flat)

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
        exact = self.comp.evaluate_batched(flat.size, lambda k: self.points(flat[k]), batch=200_000)[0]
        return far + int(np.count_nonzero(exact <= level))


class _Samples(_Grid):
    """Values at explicit points (Monte Carlo samples), not on a mesh."""

    def __init__(self, V, vol, X, comp=None, band=0.0):
        super().__init__(V, vol, None, comp, band)
        self.X = X

    @property
    def nbytes(self) -> int:
        return self.V.nbytes + self.X.nbytes

    def points(self, flat: np.ndarray) -> np.ndarray:
        return self.X[flat]


_lock = threading.Lock()
_pending: dict[str, threading.Event] = {}   # grids being computed (by the prefetch thread, say)


def grid_values(cand, sub, shape) -> _Grid:
    """V of ``cand`` on the layout ``shape`` of ``sub``'s box (see _compute), cached by content."""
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
        hit = _compute(cand, sub, shape)
        _insert(key, hit)
        return hit
    finally:
        with _lock:
            _pending.pop(key, None)
        mine.set()


def count_below(cand, sub, layout, level: float) -> tuple[int, int]:
    """(points with V <= level, points) on ``layout`` of ``sub``'s box: the count
    ``_Grid.count_below`` gives, remembered by content and level."""
    key = (_content_key(cand, sub, layout), float(level))
    with _lock:
        hit = _counts.get(key)
        if hit is not None:
            _counts.move_to_end(key)
            return hit
    grid = grid_values(cand, sub, layout)
    counted = (grid.count_below(float(level)), int(grid.V.shape[0]))
    with _lock:
        _counts[key] = counted
        while len(_counts) > COUNT_ENTRIES:
            _counts.popitem(last=False)
    return counted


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
    from cvnl_lang.report.measure import layout_for
    layouts = [layout_for(sub, shape) for _cand, sub in items]
    points = sum(_point_count(lay, len(sub.states)) for lay, (_cand, sub) in zip(layouts, items))
    if not items or 4 * points > CACHE_BYTES // 2:  # float32 values
        return None
    def work():
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        except (AttributeError, OSError):
            pass  # not Linux: an ordinary thread
        for (cand, sub), layout in zip(items, layouts):
            try:
                grid_values(cand, sub, layout)
            except Exception:  # noqa: BLE001 - the report recomputes (and reports) it in the foreground
                return
    t = threading.Thread(target=work, name="area-prefetch", daemon=True)
    t.start()
    return t


# Layouts other than a node grid's shape (a tuple of point counts): ("cells", k) is the k^n grid
# of cell midpoints, each point weighing one cell's volume exactly; ("samples", count, seed) is
# count uniform samples of the box from a fixed seed.
CELLS, SAMPLES = "cells", "samples"


def _point_count(layout, dimension: int) -> int:
    if layout[0] == CELLS:
        return int(layout[1]) ** dimension
    if layout[0] == SAMPLES:
        return int(layout[1])
    return int(np.prod(layout))


def _compute(cand, sub, layout) -> _Grid:
    if layout[0] == CELLS:
        return _compute_cells(cand, sub, int(layout[1]))
    if layout[0] == SAMPLES:
        return _compute_samples(cand, sub, int(layout[1]), int(layout[2]))
    return _compute_grid(cand, sub, layout)


def box_volume(sub) -> float:
    return float(np.prod([float(st.hi) - float(st.lo) for st in sub.states]))


def _batched_values(cand, comp: CompiledExpressions, count: int, points_of, batch: int = BATCH):
    """V at the points points_of(flat indices) for flat in 0..count-1, a batch at a time so the
    points never exist all at once; (V, band) as _Grid takes them (band 0: exact float64).
    ``batch`` applies to candidates without networks; networks always go BATCH points at a time."""
    if not cand.functions:
        return comp.evaluate_batched(count, points_of, batch=batch)[0], 0.0
    V = comp.evaluate_batched(count, points_of, mlp_dtype=torch.float32, dtype=np.float32)[0]
    sample = np.linspace(0, count - 1, min(SAMPLE, count)).astype(np.int64)
    exact = comp.evaluate(points_of(sample))[0]
    err = float(np.max(np.abs(exact - V[sample].astype(np.float64))))
    return V, SAFETY * err + 1e-6 * (1.0 + float(np.max(np.abs(exact))))


def _compute_mesh(cand, sub, axes, batch: int = BATCH) -> _Grid:
    comp = compile_candidate(cand)
    count = int(np.prod([len(a) for a in axes]))
    V, band = _batched_values(cand, comp, count, lambda flat: mesh_points(axes, flat), batch)
    return _Grid(V, box_volume(sub), axes, comp if cand.functions else None, band)


def _compute_cells(cand, sub, side: int) -> _Grid:
    axes = []
    for st in sub.states:
        lo, hi = float(st.lo), float(st.hi)
        axes.append(lo + (np.arange(side) + 0.5) * ((hi - lo) / side))
    return _compute_mesh(cand, sub, axes)


def _compute_samples(cand, sub, count: int, seed: int) -> _Samples:
    lo = np.array([float(st.lo) for st in sub.states])
    hi = np.array([float(st.hi) for st in sub.states])
    X = lo + (hi - lo) * np.random.default_rng(seed).random((count, len(lo)))
    comp = compile_candidate(cand)
    V, band = _batched_values(cand, comp, count, lambda flat: X[flat])
    return _Samples(V, box_volume(sub), X, comp if cand.functions else None, band)


def values_at(cand, X: np.ndarray) -> np.ndarray:
    """V at the points X (rows), in float64: for plots, uncached."""
    return compile_candidate(cand).evaluate_batched(X.shape[0], lambda flat: X[flat])[0]


def _compute_grid(cand, sub, shape) -> _Grid:
    n = len(sub.states)
    side = shape if len(shape) == n else tuple([int(round((shape[0] * shape[-1]) ** (1 / n)))] * n)
    axes = [np.linspace(float(st.lo), float(st.hi), k) for st, k in zip(sub.states, side)]
    # a node grid of a candidate without networks goes in one batch, so that its values never
    # depend on numpy giving the same bits in batches of other sizes: the reports' 2-D and 1-D
    # areas stay reproducible to the last digit (such a grid is small enough to hold at once)
    return _compute_mesh(cand, sub, axes, batch=max(1, int(np.prod(side))))


def sublevel_area(cand, sub, level, shape=DEFAULT_GRID) -> float:
    if level is None:
        return 0.0
    below, total = count_below(cand, sub, shape, float(level))
    return box_volume(sub) * float(below) / total


def area_table(ctx, kind: str, levels: dict, shape=DEFAULT_GRID) -> dict[str, float]:
    """Each subsystem's certified measure (report/measure.py): for 2-D subsystems the grid area
    above on ``shape``; length, volume or n-volume for the others, so sums are of measures."""
    from cvnl_lang.report.measure import measure_table
    return {n: m.value for n, m in measure_table(ctx, kind, levels, shape).items()}


def total_area(ctx, kind: str, levels: dict, shape=DEFAULT_GRID) -> float:
    return sum(area_table(ctx, kind, levels, shape).values())
