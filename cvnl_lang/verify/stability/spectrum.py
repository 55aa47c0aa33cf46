"""The rightmost eigenvalue of A_net in floating point (a hint for enclose.py, never a claim)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

# dense LAPACK up to this size, where a full decomposition is still quick; ARPACK above it
DENSE_MAX = 400
# ARPACK can fail on clustered spectra: dense LAPACK is the fallback up to this size (the largest
# a dense decomposition handles in seconds rather than minutes)
DENSE_FALLBACK_MAX = 4000
ARPACK_EIGENVALUES = 6


@dataclass
class Eigenpair:
    value: complex
    vector: np.ndarray
    method: str          # "dense" | "arpack"


def rightmost_eigenpair(matrix: scipy.sparse.spmatrix) -> Eigenpair | None:
    """The eigenvalue of largest real part (Im >= 0 of a conjugate pair) and its eigenvector."""
    n = matrix.shape[0]
    if n == 0:
        return None
    if n <= DENSE_MAX:
        return _dense(matrix)
    try:
        # a fixed start vector makes runs reproducible; a random-looking one is not orthogonal to
        # the symmetric or antisymmetric modes that a constant vector would miss
        start = np.random.default_rng(0).standard_normal(n)
        values, vectors = scipy.sparse.linalg.eigs(matrix.astype(float), k=min(ARPACK_EIGENVALUES, n - 2),
                                                   which="LR", v0=start)
    except (scipy.sparse.linalg.ArpackNoConvergence, scipy.sparse.linalg.ArpackError):
        return _dense(matrix) if n <= DENSE_FALLBACK_MAX else None
    return _pick(values, vectors, "arpack")


def _dense(matrix) -> Eigenpair:
    dense = matrix.toarray() if scipy.sparse.issparse(matrix) else np.asarray(matrix, dtype=float)
    values, vectors = np.linalg.eig(dense)
    return _pick(values, vectors, "dense")


def _pick(values: np.ndarray, vectors: np.ndarray, method: str) -> Eigenpair:
    # largest real part; of a conjugate pair (equal real parts up to rounding) the one with Im >= 0
    scale = max(1.0, float(np.max(np.abs(values))))
    best = max(range(len(values)), key=lambda i: (round(values[i].real / (1e-12 * scale)), values[i].imag))
    return Eigenpair(complex(values[best]), np.asarray(vectors[:, best]), method)
