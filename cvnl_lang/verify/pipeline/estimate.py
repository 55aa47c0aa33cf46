"""Grid estimates of the reach chain, to steer level searches cheaply (never a proof).

Per subsystem and candidate kind, V, ∇V·f and the coupling coefficients are evaluated once on a
grid of the box; every chain iteration is then array arithmetic. The search picks start levels
with these estimates; the pipeline then runs the chosen chain through the sound verifier, and
only that run is certified (a failed certified run makes the search step back).
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import sympy as sp

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.verify.pipeline.numeric import _Compiled

GRID_SIDE = 301


@dataclass
class SubsystemGrid:
    name: str
    X: np.ndarray            # (N, n) grid points
    V: np.ndarray
    Lf: np.ndarray           # ∇V·f_i
    cell_area: float


@dataclass
class CouplingGrid:
    target: str
    source: str
    a: np.ndarray            # term at x_j = 0
    b: list[np.ndarray]      # coefficient of each source state (affine terms)
    affine: bool


def _eval(exprs, variables, functions, X) -> list[np.ndarray]:
    """Each expression evaluated at the rows of X (numpy; neural functions by forward pass)."""
    return [_Compiled(Obligation("estimate", "box", tuple(variables), {}, (), e, None, functions=functions))
            .evaluate(X)[0] for e in exprs]


class ChainEstimator:
    def __init__(self, ctx, kind: str, side: int = GRID_SIDE, slack: float = 0.01):
        # slack: estimated inner levels are inflated by this fraction of the band, because grid
        # estimates undershoot the certified sups the real run will produce.
        self.ctx, self.kind, self.slack = ctx, kind, slack
        self.grids: dict[str, SubsystemGrid] = {}
        self.couplings: list[CouplingGrid] = []
        for sub in ctx.ir.subsystems:
            d = ctx.der.subsystems[sub.name]
            cand = ctx.candidates[kind][sub.name]
            axes = [np.linspace(float(st.lo), float(st.hi), side) for st in sub.states]
            mesh = np.meshgrid(*axes, indexing="ij")
            X = np.stack([m.ravel() for m in mesh], axis=1)
            V, Lf = _eval([cand.V, cand.lie_derivative(d.f)], d.symbols, cand.functions, X)
            vol = float(np.prod([float(st.hi) - float(st.lo) for st in sub.states]))
            self.grids[sub.name] = SubsystemGrid(sub.name, X, V, Lf, vol / X.shape[0])
        for (t, s), cd in ctx.der.couplings.items():
            cand = ctx.candidates[kind][t]
            dt, ds = ctx.der.subsystems[t], ctx.der.subsystems[s]
            term = sp.Add(*[g * Gk for g, Gk in zip(cand.grad, list(cd.G))])
            src = list(ds.symbols)
            affine = all(sp.diff(term, p, q) == 0 for p in src for q in src)
            base = term.subs({x: 0 for x in src})
            coeffs = [sp.diff(term, x) for x in src] if affine else []
            X = self.grids[t].X
            vals = _eval([base] + coeffs, dt.symbols, cand.functions, X)
            self.couplings.append(CouplingGrid(t, s, vals[0], vals[1:], affine))

    def source_box(self, name: str, level: float):
        g = self.grids[name]
        m = g.V <= level
        if not m.any():
            return np.zeros(g.X.shape[1]), np.zeros(g.X.shape[1])
        return g.X[m].min(axis=0), g.X[m].max(axis=0)

    def chain(self, start: dict, target: dict, max_iter: int = 40, stall: float = 1e-4) -> tuple[bool, list[dict]]:
        names = list(self.grids)
        v = {n: float(start[n]) for n in names}
        seq = [dict(v)]
        eps = float(self.ctx.eps)
        for _ in range(max_iter):
            if all(v[n] <= float(target[n]) for n in names):
                return True, seq
            boxes = {n: self.source_box(n, v[n]) for n in names}
            total = {n: self.grids[n].Lf.copy() for n in names}
            for cg in self.couplings:
                lo, hi = boxes[cg.source]
                mid, rad = (lo + hi) / 2, (hi - lo) / 2
                add = cg.a.copy()
                if cg.affine:
                    for k, bk in enumerate(cg.b):
                        add += bk * mid[k] + np.abs(bk) * rad[k]
                total[cg.target] += add
            c = {}
            for n in names:
                g = self.grids[n]
                viol = (g.V <= v[n]) & (total[n] >= -eps)
                if viol.any():
                    est = max(float(g.V[viol].max()), 1e-12)
                    c[n] = est + self.slack * (v[n] - est) if est < v[n] else est
                else:
                    c[n] = min(float(target[n]), v[n])
                if c[n] > v[n]:
                    return False, seq
            progress = max((v[n] - c[n]) / max(v[n], 1e-300) for n in names)
            seq.append(dict(c))
            v = c
            if progress < stall and not all(v[n] <= float(target[n]) for n in names):
                return False, seq
        return all(v[n] <= float(target[n]) for n in names), seq

    def area(self, name: str, level) -> float:
        g = self.grids[name]
        return float(np.count_nonzero(g.V <= float(level))) * g.cell_area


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
