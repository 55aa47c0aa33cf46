"""Grid estimates of the reach chain, to steer level searches cheaply (never a proof).

Per subsystem and candidate kind, V, ∇V·f and the coupling coefficients are evaluated together
on a grid that follows the current sublevel set (its padded bounding box), so small sets are
resolved as finely as large ones. The search picks start levels
with these estimates; the pipeline then runs the chosen chain through the sound verifier, and
only that run is certified (a failed certified run makes the search step back).
"""
from __future__ import annotations

import os
import threading
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from fractions import Fraction

import numpy as np
import sympy as sp
import torch

from cvnl_lang.compiler.obligation import Constraint, Obligation
from cvnl_lang.grid import CompiledObligation as _Compiled

GRID_SIDE = 161
# grids kept for reuse, least recently used dropped first: memory stays bounded however many
# subsystems the network has (a 161 x 161 grid of a neural subsystem with its couplings: ~2 MB)
CACHE_BYTES = 384 * 2 ** 20
CONTRACTION_MARGIN = 2e-3
# the subsystems of one chain step are estimated side by side in threads: their time is in torch's
# and numpy's grid evaluations, which release the GIL, and it comes while the verifier's workers
# wait for the search's next query (1.7x on two cores for vdp10's nets)
ESTIMATE_THREADS = max(1, min(4, os.cpu_count() or 1))


def _points_per_axis(side: int, dim: int) -> int:
    """``side`` points per axis up to 2-D; above, as many as keep the grid near side^2 points (a
    161^4 grid of a 4-D subsystem would need gigabytes)."""
    return side if dim <= 2 else max(5, int(side ** (2 / dim)))


def _nbytes(item) -> int:
    X, vals = item
    return X.nbytes + sum(np.asarray(v).nbytes for v in vals)


class _SubsystemModel:
    """V, ∇V·f_i and the coefficients of every coupling into this subsystem, evaluated together
    (one MLP pass) on grids that follow the current sublevel set."""

    def __init__(self, ctx, kind: str, name: str, side: int):
        d = ctx.der.subsystems[name]
        cand = ctx.candidates[kind][name]
        self.name, self.side = name, side
        self.full = np.array([[float(st.lo), float(st.hi)] for st in ctx.ir.subsystem(name).states])
        exprs = [cand.V, cand.lie_derivative(d.f)]
        self.couplings = []  # (source, index of the term at x_j = 0, indices of its x_j coefficients)
        for (t, s), cd in ctx.der.couplings.items():
            if t != name:
                continue
            term = sp.Add(*[g * Gk for g, Gk in zip(cand.grad, list(cd.G))])
            src = list(ctx.der.subsystems[s].symbols)
            # Estimate only: a term that is not affine in x_j is linearised at x_j = 0 here; the
            # certified run keeps such x_j as search variables.
            k0 = len(exprs)
            exprs.append(term.subs({x: 0 for x in src}))
            exprs += [sp.diff(term, x).subs({y: 0 for y in src}) for x in src]
            self.couplings.append((s, k0, list(range(k0 + 1, k0 + 1 + len(src)))))
        ob = Obligation("estimate", "box", tuple(d.symbols), {}, tuple(Constraint(e) for e in exprs[1:]), exprs[0],
                        None, functions=cand.functions)
        self.compiled = _Compiled(ob)

    def evaluate(self, bbox: np.ndarray):
        axes = [np.linspace(lo, hi, _points_per_axis(self.side, len(bbox))) if hi > lo else np.array([lo])
                for lo, hi in bbox]
        mesh = np.meshgrid(*axes, indexing="ij")
        X = np.stack([m.ravel() for m in mesh], axis=1)
        # networks in float32: an estimate only steers the certified searches, so its precision is spare
        vals = self.compiled.evaluate(X, mlp_dtype=torch.float32)
        return X, vals + [local_variation(vals[0], tuple(len(a) for a in axes))]

    def bbox_of(self, X, mask, bbox) -> np.ndarray:
        """Bounding box of the masked grid points, padded by one cell, inside the full box."""
        if not mask.any():
            return np.zeros_like(bbox)
        pad = (bbox[:, 1] - bbox[:, 0]) / max(1, _points_per_axis(self.side, len(bbox)) - 1)
        # X is the 'ij' mesh of bbox's axes, so along axis k the extreme masked coordinates are
        # found from the mask's projection on that axis (no copy of the masked points)
        n = X.shape[1]
        shape = tuple(_points_per_axis(self.side, len(bbox)) if hi > lo else 1 for lo, hi in bbox)
        grid, marked = X.reshape(shape + (n,)), mask.reshape(shape)
        first, last = np.empty(n), np.empty(n)
        for k in range(n):
            line = marked.any(axis=tuple(j for j in range(n) if j != k)) if n > 1 else marked
            idx = np.flatnonzero(line)
            coord = grid[(0,) * k + (slice(None),) + (0,) * (n - k - 1) + (k,)]
            first[k], last[k] = coord[idx[0]], coord[idx[-1]]
        lo = np.maximum(first - pad, self.full[:, 0])
        hi = np.minimum(last + pad, self.full[:, 1])
        return np.stack([lo, hi], axis=1)


def local_variation(V: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Per grid point, the largest change of V to a neighbouring grid point: how far above the
    level a point may lie and still have level-set points within its cell."""
    grid = V.reshape(shape)
    out = np.zeros_like(grid)
    for axis in range(grid.ndim):
        if grid.shape[axis] < 2:
            continue
        d = np.abs(np.diff(grid, axis=axis))
        lead = [slice(None)] * grid.ndim
        trail = [slice(None)] * grid.ndim
        lead[axis], trail[axis] = slice(1, None), slice(None, -1)
        out[tuple(lead)] = np.maximum(out[tuple(lead)], d)
        out[tuple(trail)] = np.maximum(out[tuple(trail)], d)
    return out.ravel()


class ChainEstimator:
    def __init__(self, ctx, kind: str, side: int = GRID_SIDE, slack: float = 0.01):
        # slack: estimated inner levels are inflated by this fraction of the band, because grid
        # estimates undershoot the certified sups the real run will produce.
        self.ctx, self.kind, self.slack = ctx, kind, slack
        self.models = {s.name: _SubsystemModel(ctx, kind, s.name, side) for s in ctx.ir.subsystems}
        self._cache: OrderedDict = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def _eval(self, n, bbox):
        key = (n, bbox.tobytes())
        with self._lock:
            hit = self._cache.get(key)
            if hit is not None:
                self._cache.move_to_end(key)
                return hit
        hit = self.models[n].evaluate(bbox)
        with self._lock:
            self._cache[key] = hit
            self._bytes += _nbytes(hit)
            while self._bytes > CACHE_BYTES and len(self._cache) > 1:  # least recently used first
                _k, old = self._cache.popitem(last=False)
                self._bytes -= _nbytes(old)
        return hit

    @staticmethod
    def _each(fn, names: list) -> list:
        """[fn(n) for n in names], side by side in threads (each n's work is independent)."""
        if ESTIMATE_THREADS == 1 or len(names) < 2:
            return [fn(n) for n in names]
        with ThreadPoolExecutor(min(ESTIMATE_THREADS, len(names)), thread_name_prefix="estimate") as pool:
            return list(pool.map(fn, names))

    def level_set(self, n: str, level: float, bbox: np.ndarray):
        """Grid values on the bounding box of {V_n <= level} (found by refining from bbox)."""
        m = self.models[n]
        X, vals = self._eval(n, bbox)
        bbox = m.bbox_of(X, vals[0] <= level, bbox)
        X, vals = self._eval(n, bbox)
        return X, vals, vals[0] <= level, bbox

    def step(self, v: dict, target: dict, bbox: dict | None = None, robust: float = 0.0) -> dict | None:
        """Estimated inner levels c for outer levels v (one Jacobi iteration), or None when some
        subsystem would not contract. ``bbox`` (updated in place) carries the grids' boxes.
        ``robust`` > 0 counts a point as violating unless the couplings use at most a (1 - robust)
        share of the subsystem's own decrease: a margin for searches that go right to the edge."""
        names = list(self.models)
        bbox = bbox if bbox is not None else {n: self.models[n].full.copy() for n in names}
        eps = float(self.ctx.eps)
        sets = self._each(lambda n: self.level_set(n, float(v[n]), bbox.get(n, self.models[n].full.copy())), names)
        evals, src = {}, {}
        for n, (X, vals, mask, box) in zip(names, sets):
            bbox[n] = box
            evals[n] = (X, vals, mask)
            src[n] = self.models[n].bbox_of(X, mask, box)

        def inner(n):
            """n's estimated inner level; None when n would not contract."""
            X, vals, mask = evals[n]
            vn = float(v[n])
            total = vals[1].copy()
            if robust > 0:
                total -= robust * np.minimum(vals[1], 0.0)  # (1 - robust) ∇V·f where it decreases
            for s, ka, kb in self.models[n].couplings:
                mid, rad = (src[s][:, 0] + src[s][:, 1]) / 2, (src[s][:, 1] - src[s][:, 0]) / 2
                total += vals[ka]
                for k, idx in enumerate(kb):
                    total += vals[idx] * mid[k] + np.abs(vals[idx]) * rad[k]
            # the band's top lies between grid points: points within one cell above the level count
            # too, so a violating sliver thinner than the grid is not missed
            near = vals[0] <= vn + vals[-1]
            viol = near & (total >= -eps)
            if not viol.any():
                return min(float(target[n]), vn)
            # the certified sup may exceed the grid maximum by the verifier's tolerance
            est = max(float(vals[0][viol].max()), 1e-12) + 2 * self.ctx.level_tol
            # a violating sliver at the top of the band is thinner than the grid: an estimate
            # this close to the outer level would not certify, so count it as no contraction
            if est >= vn * (1 - CONTRACTION_MARGIN):
                return None
            return est + self.slack * (vn - est)

        c = dict(zip(names, self._each(inner, names)))
        self.stuck = [n for n, x in c.items() if x is None]   # who did not contract (why a chain fails)
        return None if self.stuck else c

    def chain(self, start: dict, target: dict, max_iter: int = 40, stall: float = 1e-4,
              robust: float = 0.0) -> tuple[bool, list[dict]]:
        names = list(self.models)
        v = {n: float(start[n]) for n in names}
        seq = [dict(v)]
        bbox = {n: self.models[n].full.copy() for n in names}
        for _ in range(max_iter):
            if all(v[n] <= float(target[n]) for n in names):
                return True, seq
            c = self.step(v, target, bbox, robust)
            if c is None:
                return False, seq
            progress = max((v[n] - c[n]) / max(v[n], 1e-300) for n in names)
            seq.append(dict(c))
            v = c
            if progress < stall and not all(v[n] <= float(target[n]) for n in names):
                self.stuck = []    # every one contracts, too slowly to reach the target
                return False, seq
        return all(v[n] <= float(target[n]) for n in names), seq

    def area(self, n: str, level) -> float:
        m = self.models[n]
        X, vals = self._eval(n, m.full)
        vol = float(np.prod(m.full[:, 1] - m.full[:, 0]))
        return vol * float(np.count_nonzero(vals[0] <= float(level))) / X.shape[0]


def bisect_uniform(ok, lo: float = 0.0, hi: float = 1.0, step: float = 1 / 128) -> float | None:
    """Largest s on the grid k*step in (lo, hi] with ok(s), assuming rough monotonicity (estimate only:
    each chosen s is re-certified by the caller, so a non-monotone case costs area, not soundness)."""
    if ok(hi):
        return hi
    best = None
    a, b = lo, hi
    while b - a > step:
        m = round(((a + b) / 2) / step) * step
        if m <= a or m >= b:
            break
        if ok(m):
            best, a = m, m
        else:
            b = m
    return best


def as_fraction_levels(levels: dict) -> dict:
    return {k: Fraction(v) for k, v in levels.items()}
