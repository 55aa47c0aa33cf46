"""Network local stability (Proposition 1): build an upper bound of Λ and find p > 0, p <= c,
with Λp < 0, checked in exact rational arithmetic.

Soundness: every quantity entering Λ is replaced by a rational bound in the direction that can
only increase Λ's entries (r_ij upward, λmax(P_i) upward, λmin(P_i) and λmin(Q_i) downward).
Off-diagonal entries are >= 0 (Λ is Metzler), so for p > 0, Λ_true p <= Λ_bound p entrywise, and
Λ_bound p < 0 implies the proposition's hypothesis. The check itself uses Fractions only.

p is found by an LP (maximise t with p_i >= t c_i, Λp <= -τ·c, 0 < p <= c: a balanced p), then rounded to
rationals and re-checked exactly; a Perron-style fallback p = (-Λ)^{-1} c scaled into [0, c] is
tried when the LP is unavailable or its rounded answer fails the exact check.
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np


@dataclass(frozen=True)
class SubsystemBounds:
    lam_min_Q: Fraction   # lower bound of λmin(Q_i)
    lam_min_P: Fraction   # lower bound of λmin(P_i) (> 0)
    lam_max_P: Fraction   # upper bound of λmax(P_i)


def build_lambda(names: list[str], bounds: dict[str, SubsystemBounds], r_self: dict[str, Fraction],
                 r_pair: dict[tuple[str, str], Fraction]) -> list[list[Fraction]]:
    """Λ from (gain1)/(gain2) with sound rational bounds; r_pair[(i, j)] bounds ||P_i DG_ij||."""
    idx = {n: k for k, n in enumerate(names)}
    lam = [[Fraction(0)] * len(names) for _ in names]
    for i in names:
        b = bounds[i]
        coupling_sum = sum((r for (t, _s), r in r_pair.items() if t == i), Fraction(0))
        lam[idx[i]][idx[i]] = -b.lam_min_Q / b.lam_max_P + 2 * (r_self[i] + coupling_sum) / b.lam_min_P
    for (i, j), r in r_pair.items():
        lam[idx[i]][idx[j]] += r / bounds[j].lam_min_P
    return lam


def check_decrease(lam: list[list[Fraction]], p: list[Fraction]) -> list[Fraction]:
    """(Λp)_i exactly."""
    return [sum((lam[i][k] * p[k] for k in range(len(p))), Fraction(0)) for i in range(len(p))]


def is_certified(lam, p, c) -> bool:
    return all(0 < pi <= ci for pi, ci in zip(p, c)) and all(v < 0 for v in check_decrease(lam, p))


def _rationalize(x: float) -> Fraction:
    return Fraction(x).limit_denominator(10 ** 12)


def find_p(lam: list[list[Fraction]], c: list[Fraction]) -> list[Fraction] | None:
    """A positive p <= c with Λp < 0 (exactly verified), or None."""
    n = len(c)
    L = np.array([[float(v) for v in row] for row in lam])
    cf = np.array([float(v) for v in c])
    candidates: list[np.ndarray] = []
    try:
        from scipy.optimize import linprog
        # variables (p_1..p_n, t): maximise t (+ a little of Σ p_i/c_i) with p_i >= t c_i, so the
        # local set is balanced across subsystems (the reach chain has to reach every p_i).
        obj = np.concatenate([-1e-3 / cf, [-1.0]])
        A_bal = np.hstack([-np.eye(n), cf[:, None]])          # t c_i - p_i <= 0
        for tau in (1e-6, 1e-9, 0.0):
            A = np.vstack([np.hstack([L, np.zeros((n, 1))]), A_bal])
            b = np.concatenate([-tau * cf, np.zeros(n)])
            res = linprog(obj, A_ub=A, b_ub=b, bounds=[(1e-12 * ci, ci) for ci in cf] + [(0, 1)], method="highs")
            if res.status == 0:
                candidates.append(res.x[:n])
    except (ImportError, ValueError):
        pass
    try:  # Perron-style: -Λ nonsingular M-matrix => (-Λ)^{-1} >= 0, so p = (-Λ)^{-1} c > 0 decreases
        q = np.linalg.solve(-L, cf)
        if np.all(q > 0):
            candidates.append(q * min(1.0, float(np.min(cf / q))))
    except np.linalg.LinAlgError:
        pass
    for x in candidates:
        for shrink in (1.0, 1 - 1e-9, 1 - 1e-6, 1 - 1e-3):
            p = [min(_rationalize(xi * shrink), ci) for xi, ci in zip(x, c)]
            if is_certified(lam, p, c):
                return p
    return None
