"""The network's Jacobian at the origin.

A_net has A_i = D f_i(0) in diagonal block i; a coupling i <- j adds D_{x_i} G_ij(0, 0) to block
(i, i) and D_{x_j} G_ij(0, 0) to block (i, j). Entries are kept exactly (Fractions) where they are
rational, so an eigenvalue enclosure can rest on the true matrix rather than its float copy.
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import scipy.sparse
import sympy as sp


@dataclass
class NetworkJacobian:
    names: list[str]                          # subsystems, in state order
    slices: dict[str, slice]                  # subsystem -> its rows/columns in A_net
    entries: dict[tuple[int, int], Fraction]  # exact nonzero entries (all of them when `exact`)
    matrix: scipy.sparse.csr_matrix           # float copy
    exact: bool                               # False: some entry is irrational, `entries` is incomplete

    @property
    def size(self) -> int:
        return self.matrix.shape[0]


class NotNumeric(ValueError):
    """A Jacobian entry at the origin still holds a symbol (it cannot be evaluated)."""


def _value(entry: sp.Expr) -> tuple[Fraction | None, float]:
    if isinstance(entry, sp.Rational):
        exact = Fraction(int(entry.p), int(entry.q))
        return exact, float(exact)
    if not entry.is_number:
        raise NotNumeric(str(entry))
    return None, float(entry)


def network_jacobian(der, names: list[str]) -> NetworkJacobian | None:
    """A_net of the derivation ``der``; None when an entry cannot be evaluated at the origin."""
    slices, start = {}, 0
    for n in names:
        size = len(der.subsystems[n].symbols)
        slices[n] = slice(start, start + size)
        start += size
    exact_sum: dict[tuple[int, int], Fraction] = {}
    irrational_sum: dict[tuple[int, int], float] = {}   # the float part of irrational entries
    exact = True

    def add(row0: int, col0: int, block: sp.Matrix) -> None:
        nonlocal exact
        for i in range(block.rows):
            for j in range(block.cols):
                entry = block[i, j]
                if entry == 0:
                    continue
                value, approx = _value(entry)
                key = (row0 + i, col0 + j)
                if value is None:
                    exact = False
                    irrational_sum[key] = irrational_sum.get(key, 0.0) + approx
                else:
                    exact_sum[key] = exact_sum.get(key, Fraction(0)) + value

    try:
        for n in names:
            add(slices[n].start, slices[n].start, der.subsystems[n].A)
        for (target, source), coupling in der.couplings.items():
            # xreplace rebuilds the expression, so cos(0), 0 * k and the like evaluate on the way
            at_origin = coupling.DG.xreplace({v: sp.Integer(0) for v in coupling.variables})
            width = len(der.subsystems[target].symbols)
            add(slices[target].start, slices[target].start, at_origin[:, :width])
            add(slices[target].start, slices[source].start, at_origin[:, width:])
    except NotNumeric:
        return None
    values = {k: float(v) for k, v in exact_sum.items() if v != 0}
    for k, v in irrational_sum.items():
        values[k] = values.get(k, 0.0) + v
    keys = [k for k, v in values.items() if v != 0.0]
    rows = np.array([k[0] for k in keys], dtype=np.int64)
    cols = np.array([k[1] for k in keys], dtype=np.int64)
    vals = np.array([values[k] for k in keys], dtype=float)
    matrix = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(start, start))
    entries = {k: v for k, v in exact_sum.items() if v != 0}
    return NetworkJacobian(list(names), slices, entries, matrix, exact)


def mode_shares(jac: NetworkJacobian, vector: np.ndarray) -> dict[str, float]:
    """Each subsystem's share of the eigenvector's squared norm (the shares add up to 1)."""
    weights = np.abs(np.asarray(vector)) ** 2
    total = float(weights.sum()) or 1.0
    return {n: float(weights[s].sum()) / total for n, s in jac.slices.items()}
