"""Exact rational linear algebra for the checker: definiteness and eigenvalue bounds."""
from __future__ import annotations

from fractions import Fraction

import sympy as sp


def to_fraction(x) -> Fraction:
    r = sp.Rational(x)
    if not isinstance(r, sp.Rational):
        raise ValueError(f"not an exact rational: {x}")
    return Fraction(int(r.p), int(r.q))


def is_psd(M: list[list[Fraction]]) -> bool:
    """Is the symmetric rational matrix M positive semidefinite? Exact symmetric elimination:
    a negative pivot refutes; a zero pivot needs its whole row zero (else a 2x2 minor is negative)."""
    A = [list(r) for r in M]
    while A:
        a = A[0][0]
        if a < 0:
            return False
        if a == 0:
            if any(v != 0 for v in A[0][1:]):
                return False
            A = [r[1:] for r in A[1:]]
            continue
        A = [[A[i][j] - A[i][0] * A[0][j] / a for j in range(1, len(A))] for i in range(1, len(A))]
    return True


def is_pd(M: list[list[Fraction]]) -> bool:
    """Is the symmetric rational matrix M positive definite? Exact symmetric elimination: every
    pivot must be positive."""
    A = [list(r) for r in M]
    while A:
        a = A[0][0]
        if a <= 0:
            return False
        A = [[A[i][j] - A[i][0] * A[0][j] / a for j in range(1, len(A))] for i in range(1, len(A))]
    return True


def shifted(M: sp.Matrix, t: Fraction, sign: int) -> list[list[Fraction]]:
    """sign * (M - t I) as Fractions."""
    n = M.rows
    return [[sign * (to_fraction(M[i, j]) - (t if i == j else 0)) for j in range(n)] for i in range(n)]


def lam_min_at_least(M: sp.Matrix, t: Fraction) -> bool:
    return is_psd(shifted(M, t, 1))


def lam_max_at_most(M: sp.Matrix, t: Fraction) -> bool:
    return is_psd(shifted(M, t, -1))


def lam_min_at_least_pencil(Q: sp.Matrix, P: sp.Matrix, mu: Fraction) -> bool:
    """Q - mu P >= 0 (so x'Qx >= mu x'Px for every x)."""
    n = Q.rows
    return is_psd([[to_fraction(Q[i, j]) - mu * to_fraction(P[i, j]) for j in range(n)] for i in range(n)])


def linearisation(f: sp.Matrix, symbols) -> sp.Matrix:
    """A = Df(0), exact; an irrational entry is an error."""
    J = f.jacobian(sp.Matrix(symbols)).subs({s: 0 for s in symbols})
    for v in J:
        if not isinstance(v, sp.Rational):
            raise ValueError(f"Df(0) has a non-rational entry {v}")
    return J
