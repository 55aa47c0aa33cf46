"""A small sums-of-squares layer over CVXPY: polynomials with affine-in-variables coefficients.

Why CVXPY + Clarabel: CVXPY is the best-kept Python modelling layer for conic programs (stable
API, DPP parameters so one compiled problem serves a whole bisection), and Clarabel is a
maintained open-source (Apache-2.0) interior-point solver with native PSD cones: it returns
accurate, well-centred solutions and reliable infeasibility certificates, which a bisection
needs. SCS (first-order) is the fallback; it is less accurate, so the γ/β levels it finds are
rougher. Either way the SDP's answer is only a numerical claim; cvnl re-verifies V soundly.

A polynomial here maps each monomial to an affine combination of SDP variables
(``{block: {flat index: coefficient}}`` plus a constant). Only products of a *numeric* polynomial
with such a polynomial are supported: the expanding-interior steps are each linear once the
other factor is fixed, so nothing bilinear is ever built.
"""
from __future__ import annotations

import math
import warnings

import cvxpy as cp
import numpy as np
import scipy.sparse as sps

from cvnl_lang.sos import numpoly as npl
from cvnl_lang.sos.numpoly import Monomial, NumPoly

CONST = ("", 0)  # key of the constant part of a coefficient


class LinearPolynomial:
    """Polynomial whose coefficients are affine in SDP variables."""

    def __init__(self, terms: dict[Monomial, dict[tuple[str, int], float]] | None = None):
        self.terms = terms or {}

    @staticmethod
    def constant(p: NumPoly) -> "LinearPolynomial":
        return LinearPolynomial({m: {CONST: c} for m, c in p.items()})

    def __add__(self, other: "LinearPolynomial") -> "LinearPolynomial":
        out = {m: dict(row) for m, row in self.terms.items()}
        for m, row in other.terms.items():
            target = out.setdefault(m, {})
            for k, c in row.items():
                target[k] = target.get(k, 0.0) + c
        return LinearPolynomial(out)

    def __neg__(self) -> "LinearPolynomial":
        return self.scaled(-1.0)

    def __sub__(self, other: "LinearPolynomial") -> "LinearPolynomial":
        return self + (-other)

    def scaled(self, c: float) -> "LinearPolynomial":
        return LinearPolynomial({m: {k: c * v for k, v in row.items()}
                                 for m, row in self.terms.items()})

    def times(self, p: NumPoly) -> "LinearPolynomial":
        out: dict[Monomial, dict] = {}
        for m1, row in self.terms.items():
            for m2, c2 in p.items():
                m = tuple(a + b for a, b in zip(m1, m2))
                target = out.setdefault(m, {})
                for k, c in row.items():
                    target[k] = target.get(k, 0.0) + c * c2
        return LinearPolynomial(out)

    def diff(self, var: int) -> "LinearPolynomial":
        out: dict[Monomial, dict] = {}
        for m, row in self.terms.items():
            if m[var]:
                d = list(m)
                d[var] -= 1
                target = out.setdefault(tuple(d), {})
                for k, c in row.items():
                    target[k] = target.get(k, 0.0) + c * m[var]
        return LinearPolynomial(out)

    def lie_derivative(self, field: list[NumPoly]) -> "LinearPolynomial":
        out = LinearPolynomial()
        for k, fk in enumerate(field):
            out = out + self.diff(k).times(fk)
        return out

    def value(self, blocks: dict[str, np.ndarray]) -> NumPoly:
        """The numeric polynomial at the solved variable values."""
        out: NumPoly = {}
        for m, row in self.terms.items():
            total = 0.0
            for (name, idx), c in row.items():
                total += c if name == "" else c * float(blocks[name][idx])
            out[m] = total
        return out


class SOSProgram:
    """Collects variable blocks and SOS constraints ``sum_i param_i * p_i  is SOS``."""

    def __init__(self, n_vars: int):
        self.n_vars = n_vars
        self.variables: dict[str, cp.Variable] = {}
        self.constraints: list = []
        self.gram_bases: dict[str, list[Monomial]] = {}

    # --- variable blocks -------------------------------------------------------------
    def coefficient_polynomial(self, name: str, basis: list[Monomial]) -> LinearPolynomial:
        """sum_k c_k m_k with free coefficients c (a vector block)."""
        var = cp.Variable(len(basis), name=name)
        self.variables[name] = var
        return LinearPolynomial({m: {(name, k): 1.0} for k, m in enumerate(basis)})

    def scalar(self, name: str) -> tuple[cp.Variable, LinearPolynomial]:
        var = cp.Variable(1, name=name)
        self.variables[name] = var
        zero = (0,) * self.n_vars
        return var, LinearPolynomial({zero: {(name, 0): 1.0}})

    def sos_polynomial(self, name: str, basis: list[Monomial]) -> LinearPolynomial:
        """z^T G z with G PSD, z = ``basis``; G stored column-major (index i + j n)."""
        n = len(basis)
        gram = cp.Variable((n, n), PSD=True, name=name)
        self.variables[name] = gram
        self.gram_bases[name] = basis
        terms: dict[Monomial, dict] = {}
        for i, mi in enumerate(basis):
            for j, mj in enumerate(basis):
                m = tuple(a + b for a, b in zip(mi, mj))
                terms.setdefault(m, {})[(name, i + j * n)] = 1.0
        return LinearPolynomial(terms)

    # --- constraints -----------------------------------------------------------------
    def require_sos(self, name: str, parts: list[tuple[LinearPolynomial, object]]) -> None:
        """Require sum(weight * poly) to be SOS, weight a float, cp.Parameter or None (=1)."""
        support = sorted({m for p, _ in parts for m, row in p.terms.items() if row})
        basis = gram_basis(support, self.n_vars)
        gram = self.sos_polynomial(name, basis)
        monos = sorted(set(support) | set(gram.terms))
        rhs = self._affine(gram, monos)
        lhs = 0
        for poly, weight in parts:
            expr = self._affine(poly, monos)
            lhs = lhs + (expr if weight is None else weight * expr)
        self.constraints.append(lhs == rhs)

    def _affine(self, poly: LinearPolynomial, monos: list[Monomial]):
        """The coefficient vector of ``poly`` over ``monos`` as a CVXPY expression."""
        index = {m: r for r, m in enumerate(monos)}
        const = np.zeros(len(monos))
        entries: dict[str, tuple[list, list, list]] = {}
        for m, row in poly.terms.items():
            r = index[m]
            for (name, idx), c in row.items():
                if name == "":
                    const[r] += c
                else:
                    rows, cols, vals = entries.setdefault(name, ([], [], []))
                    rows.append(r)
                    cols.append(idx)
                    vals.append(c)
        expr = const
        for name, (rows, cols, vals) in entries.items():
            var = self.variables[name]
            size = var.size
            matrix = sps.csr_matrix((vals, (rows, cols)), shape=(len(monos), size))
            flat = cp.vec(var, order="F") if var.ndim == 2 else var
            expr = expr + matrix @ flat
        return expr

    def solve(self, objective=None) -> bool:
        """True when the solver reports an (accurate) optimum, i.e. the SOS program is feasible."""
        if not hasattr(self, "_problem") or objective is not None:
            self._problem = cp.Problem(objective or cp.Minimize(0), self.constraints)
        try:
            with warnings.catch_warnings():
                # "inaccurate" answers count as infeasible below; the warning is noise
                warnings.simplefilter("ignore", UserWarning)
                self._problem.solve(**solver_options())
        except cp.SolverError:
            return False
        return self._problem.status == cp.OPTIMAL

    def values(self) -> dict[str, np.ndarray]:
        out = {}
        for name, var in self.variables.items():
            val = var.value
            if val is None:
                raise RuntimeError("no solution available")
            out[name] = np.asarray(val).flatten(order="F")
        return out


def gram_basis(support: list[Monomial], n_vars: int) -> list[Monomial]:
    """Monomials z whose products z z^T can reach ``support`` (half-degree and per-variable
    bounds: a cheap subset of the Newton polytope reduction that keeps the SDP small)."""
    if not support:
        return [(0,) * n_vars]
    low = min(sum(m) for m in support)
    high = max(sum(m) for m in support)
    caps = tuple(max(m[k] for m in support) // 2 for k in range(n_vars))
    floors = tuple(min(m[k] for m in support) for k in range(n_vars))
    basis = npl.monomials(n_vars, math.ceil(low / 2), high // 2, caps)
    # a variable absent from every low-order term cannot appear alone in z at degree < half
    basis = [m for m in basis if all(2 * m[k] >= floors[k] for k in range(n_vars))]
    return basis or [(0,) * n_vars]


def solver_options() -> dict:
    if "CLARABEL" in cp.installed_solvers():
        return {"solver": cp.CLARABEL}
    return {"solver": cp.SCS, "eps": 1e-7, "max_iters": 20000}
