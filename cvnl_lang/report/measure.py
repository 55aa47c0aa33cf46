"""The certified measure of a sublevel set {x in box : V(x) <= level}, for a subsystem of any
dimension: its length (1-D), area (2-D), volume (3-D) or n-volume. A measurement for the
report, not part of any proof.

- 2-D: the node grid of report/area.py (1001 x 2201 by default), the measure of table1.md.
- 1-D: quadratic candidates exactly (the set is the interval |x| <= sqrt(level / p) clipped to
  the domain); others on a node grid of as many points as the 2-D grid.
- 3-D: a grid of CELL_SIDE^3 cell midpoints (each point weighs one cell, so the count is a
  midpoint-rule estimate without the bias of counting nodes).
- n >= 4: quadratic candidates whose ellipsoid lies inside the domain exactly; otherwise a Monte
  Carlo estimate from MC_SAMPLES uniform samples with a fixed seed, with its standard error.
"""
from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from cvnl_lang.report.area import CELLS, DEFAULT_GRID, SAMPLES, box_volume, count_below

LINE_POINTS = DEFAULT_GRID[0] * DEFAULT_GRID[1]
CELL_SIDE = 161          # 161^3 = 4.2e6 evaluations per 3-D candidate, computed once and cached
MC_SAMPLES = 2 ** 20
MC_SEED = 20240516
# measures are taken side by side in threads: their time is in torch's and numpy's grid
# evaluations, which release the GIL, and they come while the verifier's workers are idle
MEASURE_THREADS = max(1, min(4, os.cpu_count() or 1))


def side_by_side(fn, items) -> list:
    """[fn(item) for item in items], up to MEASURE_THREADS at a time, in order."""
    items = list(items)
    if len(items) < 2 or MEASURE_THREADS == 1:
        return [fn(item) for item in items]
    with ThreadPoolExecutor(MEASURE_THREADS, thread_name_prefix="measure") as pool:
        return list(pool.map(fn, items))


@dataclass(frozen=True)
class Measure:
    value: float
    dimension: int
    method: str                  # how it was obtained, as the report says it
    estimate: bool               # False: exact up to float rounding
    stderr: float | None = None  # Monte Carlo estimates only

    def to_json(self) -> dict:
        return {"value": self.value, "dimension": self.dimension, "measure": measure_name(self.dimension),
                "method": self.method, "estimate": self.estimate, "stderr": self.stderr}


def measure_name(dimension: int) -> str:
    return {1: "length", 2: "area", 3: "volume"}.get(dimension, f"{dimension}-volume")


def layout_for(sub, shape=DEFAULT_GRID):
    """The grid or samples a subsystem's non-exact measurements use (what report/area.py caches)."""
    n = len(sub.states)
    if n == 2:
        return tuple(shape)
    if n == 1:
        return (LINE_POINTS,)
    if n == 3:
        return (CELLS, CELL_SIDE)
    return (SAMPLES, MC_SAMPLES, MC_SEED)


def _describe(layout) -> str:
    if layout[0] == CELLS:
        return f"grid estimate, {layout[1]}^3 cell midpoints"
    if layout[0] == SAMPLES:
        return f"Monte Carlo estimate, {layout[1]} samples, seed {layout[2]}"
    if len(layout) == 1:
        return f"grid estimate, {layout[0]} points"
    return "grid estimate, " + " x ".join(str(k) for k in layout) + " points"


def _quadratic_matrix(cand) -> np.ndarray | None:
    P = cand.data.get("P") if cand.kind == "quadratic" else None
    return None if P is None else np.array(P.tolist(), dtype=float)


def interval_length(p: float, level: float, lo: float, hi: float) -> float:
    """Length of {x in [lo, hi] : p x^2 <= level}."""
    r = math.sqrt(max(level, 0.0) / p)
    return max(0.0, min(r, hi) - max(-r, lo))


def ellipsoid_volume(P: np.ndarray, level: float) -> float:
    """Volume of {x : x^T P x <= level} = unit-ball volume * sqrt(level^n / det P)."""
    n = P.shape[0]
    _sign, logdet = np.linalg.slogdet(P)
    log_ball = (n / 2) * math.log(math.pi) - math.lgamma(n / 2 + 1)
    return math.exp(log_ball + (n / 2) * math.log(level) - logdet / 2)


def ellipsoid_inside(P: np.ndarray, level: float, sub) -> bool:
    """Whether {x^T P x <= level} lies in the box: its extent along x_i is sqrt(level (P^-1)_ii)."""
    reach = np.sqrt(level * np.diag(np.linalg.inv(P)))
    return all(float(st.lo) <= -r and r <= float(st.hi) for st, r in zip(sub.states, reach))


def sublevel_measure(cand, sub, level, shape=DEFAULT_GRID) -> Measure:
    n = len(sub.states)
    layout = layout_for(sub, shape)
    if level is None:
        return Measure(0.0, n, "no certified level", False)
    level = float(level)
    P = _quadratic_matrix(cand)
    if P is not None and n == 1:
        st = sub.states[0]
        return Measure(interval_length(float(P[0, 0]), level, float(st.lo), float(st.hi)), 1,
                       "exact (interval)", False)
    if P is not None and n >= 4 and level > 0 and ellipsoid_inside(P, level, sub):
        return Measure(ellipsoid_volume(P, level), n, "exact (ellipsoid inside the domain)", False)
    below, count = count_below(cand, sub, layout, level)
    below = float(below)
    value = box_volume(sub) * below / count  # in sublevel_area's order of operations: 2-D areas stay bit for bit
    stderr = None
    if layout[0] == SAMPLES:
        fraction = below / count
        stderr = box_volume(sub) * math.sqrt(fraction * (1.0 - fraction) / count)
    return Measure(value, n, _describe(layout), True, stderr)


def measure_table(ctx, kind: str, levels: dict, shape=DEFAULT_GRID) -> dict[str, Measure]:
    names = list(levels)
    measures = side_by_side(lambda n: sublevel_measure(ctx.candidates[kind][n], ctx.ir.subsystem(n), levels.get(n),
                                                       shape), names)
    return dict(zip(names, measures))


class MeasureBook:
    """The measures a report asks for, computed candidate by candidate: every level asked of one
    (kind, subsystem) is measured while that candidate's grid is in the cache, so each grid is
    computed once even when a large network's grids do not all fit in the cache (asked row by row,
    a 100-subsystem neural run recomputed every grid once per row). The values are those of
    ``measure_table``: the same grids, only in another order."""

    def __init__(self, ctx, shape=DEFAULT_GRID):
        self.ctx, self.shape = ctx, shape
        self.asked: dict[tuple[str, str], list] = {}
        self.done: dict[tuple[str, str, object], Measure] = {}

    def ask(self, kind: str, levels: dict) -> None:
        for n, level in levels.items():
            self.asked.setdefault((kind, n), []).append(level)

    def measure(self) -> None:
        def one(asked):
            (kind, n), levels = asked
            cand, sub = self.ctx.candidates[kind][n], self.ctx.ir.subsystem(n)
            return {(kind, n, level): sublevel_measure(cand, sub, level, self.shape)
                    for level in dict.fromkeys(levels) if (kind, n, level) not in self.done}

        for measured in side_by_side(one, self.asked.items()):
            self.done.update(measured)

    def table(self, kind: str, levels: dict) -> dict[str, Measure]:
        return {n: self.done[(kind, n, level)] for n, level in levels.items()}

    def areas(self, kind: str, levels: dict) -> dict[str, float]:
        return {n: m.value for n, m in self.table(kind, levels).items()}
