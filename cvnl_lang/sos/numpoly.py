"""Float polynomials as ``{exponent tuple: coefficient}`` dicts, and the exact sympy bridge.

The SDP works in floats, so the inner loop uses these plain dicts (fast, no sympy). Sympy is
only touched at the edges: reading the exact dynamics in (:func:`polynomial_field`, which is
also where non-polynomial dynamics are rejected with a diagnostic) and writing the final V out.
"""
from __future__ import annotations

from fractions import Fraction
from itertools import product

import numpy as np
import sympy as sp

from cvnl_lang.diagnostics import Diagnostic, ModelError, Span

Monomial = tuple[int, ...]
NumPoly = dict[Monomial, float]

# E305/E306 are taken by the semantic checks of lyapunov/strategy blocks; these are SOS-only
NON_POLYNOMIAL = "E340"  # SOS needs polynomial dynamics
BAD_SOS_INPUT = "E341"   # origin not an equilibrium, P not positive definite, bad box


def monomials(n_vars: int, min_degree: int, max_degree: int,
              max_per_variable: Monomial | None = None) -> list[Monomial]:
    """All exponent tuples with total degree in [min_degree, max_degree], graded order."""
    out = []
    caps = max_per_variable or (max_degree,) * n_vars
    for exps in product(*(range(c + 1) for c in caps)):
        if min_degree <= sum(exps) <= max_degree:
            out.append(exps)
    return sorted(out, key=lambda m: (sum(m), tuple(-e for e in m)))


def add(*polys: NumPoly) -> NumPoly:
    out: NumPoly = {}
    for p in polys:
        for m, c in p.items():
            out[m] = out.get(m, 0.0) + c
    return out


def scale(p: NumPoly, c: float) -> NumPoly:
    return {m: c * v for m, v in p.items()}


def mul(p: NumPoly, q: NumPoly) -> NumPoly:
    out: NumPoly = {}
    for m1, c1 in p.items():
        for m2, c2 in q.items():
            m = tuple(a + b for a, b in zip(m1, m2))
            out[m] = out.get(m, 0.0) + c1 * c2
    return out


def diff(p: NumPoly, k: int) -> NumPoly:
    out: NumPoly = {}
    for m, c in p.items():
        if m[k]:
            d = list(m)
            d[k] -= 1
            out[tuple(d)] = out.get(tuple(d), 0.0) + c * m[k]
    return out


def lie_derivative(v: NumPoly, field: list[NumPoly]) -> NumPoly:
    """grad V . f"""
    return add(*(mul(diff(v, k), fk) for k, fk in enumerate(field)))


def quadratic_form(matrix: np.ndarray) -> NumPoly:
    n = matrix.shape[0]
    out: NumPoly = {}
    for i in range(n):
        for j in range(n):
            m = tuple(int(i == k) + int(j == k) for k in range(n))
            out[m] = out.get(m, 0.0) + float(matrix[i, j])
    return out


def substitute_scaling(p: NumPoly, factors: np.ndarray) -> NumPoly:
    """p(D y) for D = diag(factors)."""
    return {m: c * float(np.prod(factors ** np.array(m))) for m, c in p.items()}


def evaluate(p: NumPoly, points: np.ndarray) -> np.ndarray:
    """p at each row of ``points`` (shape (N, n))."""
    total = np.zeros(points.shape[0])
    for m, c in p.items():
        term = np.full(points.shape[0], c)
        for k, e in enumerate(m):
            if e:
                term = term * points[:, k] ** e
        total += term
    return total


def _exact(c) -> Fraction:
    if isinstance(c, sp.Rational):
        return Fraction(int(c.p), int(c.q))
    if isinstance(c, sp.Float):
        return Fraction(float(c))  # the float's exact binary value, no rounding
    raise TypeError(c)


def polynomial_field(f: sp.Matrix, x: list[sp.Symbol],
                     span: Span | None = None) -> list[dict[Monomial, Fraction]]:
    """Exact coefficients of each component of f as a polynomial in x.

    Raises ModelError E340 when a component is not a polynomial in x with numeric
    coefficients (sin, tanh, division by a state, a free parameter, ...)."""
    bad = []
    out = []
    xs = set(x)
    for k, fk in enumerate(list(f)):
        fk = sp.expand(fk)
        stray = fk.free_symbols - xs
        if stray or not fk.is_polynomial(*x):
            why = (f"unknown symbols {sorted(map(str, stray))}" if stray
                   else "it is not a polynomial in the states")
            bad.append(Diagnostic(
                NON_POLYNOMIAL,
                f"SOS Lyapunov synthesis needs polynomial dynamics, but d{x[k]}/dt = {fk} "
                f"cannot be used: {why}",
                span,
                hint="use `lyapunov quadratic` or `lyapunov neural` for this subsystem, "
                     "or replace the non-polynomial terms by a polynomial model"))
            continue
        poly = sp.Poly(fk, *x)
        coeffs = {}
        for m, c in poly.terms():
            try:
                coeffs[tuple(int(e) for e in m)] = _exact(c)
            except TypeError:
                bad.append(Diagnostic(NON_POLYNOMIAL, f"d{x[k]}/dt has a non-numeric "
                                      f"coefficient {c}", span))
        out.append(coeffs)
    if bad:
        raise ModelError(bad)
    return out


def to_float(p: dict[Monomial, Fraction]) -> NumPoly:
    return {m: float(c) for m, c in p.items() if c != 0}
