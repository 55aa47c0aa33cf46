"""A choice of Lyapunov matrices P_i made for the network, for models that give no Q.

Each subsystem gets the shifted Lyapunov solution (A_i + alpha_i I)'P_i + P_i(A_i + alpha_i I) = -I,
i.e. A_i'P_i + P_i A_i = -Q_i with Q_i = I + 2 alpha_i P_i (exact rationals): V_i = x'P_i x then
decays at least at rate 2 alpha_i, where alpha_i = f * a_i is a fraction f of the subsystem's decay
rate a_i = -max Re eig(A_i). f = 0 is Q = I; f -> 1 gives the fastest decay and the worst
conditioned P_i. The network picks f: the one whose P-weighted comparison matrix at the origin
(Step 1's Λ' of verify/steps/local_weighted.py, evaluated with the couplings' Jacobians at 0 and
no nonlinear remainder) has the most negative rightmost eigenvalue. That is a float heuristic
only: whatever P it picks, every bound Step 1 uses is then certified (or Step 1 fails).
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import sympy as sp

FRACTIONS = (0.0, 0.25, 0.5, 0.75, 0.9)


def decay_rate_float(A: sp.Matrix) -> float:
    return float(-np.linalg.eigvals(np.array(A.tolist(), dtype=float)).real.max())


def shift_for(A: sp.Matrix, fraction: float) -> Fraction:
    """alpha = fraction * decay rate, rational and (for fraction < 1) strictly below the rate."""
    if fraction <= 0:
        return Fraction(0)
    return Fraction(fraction * decay_rate_float(A) * (1 - 1e-6)).limit_denominator(10 ** 4)


def _float_P(A: np.ndarray, alpha: float) -> np.ndarray:
    from scipy.linalg import solve_continuous_lyapunov
    n = A.shape[0]
    return solve_continuous_lyapunov((A + alpha * np.eye(n)).T, -np.eye(n))


def _weighted_norm(M: np.ndarray, P_out: np.ndarray, P_in_inv: np.ndarray) -> float:
    return float(np.sqrt(max(np.trace(M.T @ P_out @ M @ P_in_inv), 0.0)))


def linear_comparison_abscissa(A: dict, DG0: dict, sizes: dict, fraction: float) -> float:
    """Rightmost eigenvalue of Λ' at the origin when every subsystem uses ``fraction``."""
    from scipy.linalg import eigh
    names = list(A)
    idx = {n: k for k, n in enumerate(names)}
    P, Pinv, L = {}, {}, np.zeros((len(names), len(names)))
    own = {n: np.zeros((sizes[n], sizes[n])) for n in names}
    for (t, _s), D in DG0.items():
        own[t] += D[:, :sizes[t]]
    for n in names:
        Af = np.array(A[n].tolist(), dtype=float)
        P[n] = _float_P(Af, fraction * decay_rate_float(A[n]))
        Pinv[n] = np.linalg.inv(P[n])
        At = Af + own[n]   # the couplings' own-state linear parts count with their sign
        Q = -(At.T @ P[n] + P[n] @ At)
        L[idx[n], idx[n]] = -float(eigh(Q, P[n], eigvals_only=True).min()) / 2
    for (t, s), D in DG0.items():
        L[idx[t], idx[s]] += _weighted_norm(D[:, sizes[t]:], P[t], Pinv[s])
    if len(names) <= 2000:
        return float(np.linalg.eigvals(L).real.max())
    from scipy.sparse import csr_matrix
    from scipy.sparse.linalg import eigs
    return float(eigs(csr_matrix(L), k=1, which="LR", return_eigenvectors=False).real.max())


def choose_fraction(A: dict, DG0: dict, sizes: dict) -> tuple[float, dict[float, float]]:
    """The fraction f with the most negative Λ' abscissa at the origin, and every f's abscissa."""
    scores = {}
    for f in FRACTIONS:
        try:
            scores[f] = linear_comparison_abscissa(A, DG0, sizes, f)
        except (np.linalg.LinAlgError, ValueError):
            continue
    if not scores:
        return 0.0, {}
    return min(scores, key=lambda f: (scores[f], f)), scores
