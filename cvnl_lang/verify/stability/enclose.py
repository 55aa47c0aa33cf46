"""A rigorous enclosure of one eigenvalue of an exact matrix near a float approximation.

Krawczyk-type eigenpair verification (Rump's method for a simple eigenvalue), in ball arithmetic
(python-flint arb/acb). Given the exact matrix A, an approximation λ~ and x~ normalised to
x~_k = 1 at its largest entry, write the unknown eigenpair as λ = λ~ + u_k, x = x~ + y, y_k = 0,
with u = y except u_k = λ - λ~. Then

    f(u) := A x - λ x = r + C u - u_k y,    r = A x~ - λ~ x~,   C = (A - λ~ I) with column k := -x~.

With R ≈ C^-1 (float) the map g(u) = u - R f(u) = -R r + (I - R C) u + R (u_k y) is enclosed on a
box Y by K(Y) = -R r + (I - R C) Y + R (Y_k · Y_v)   (Y_v: Y with entry k := 0), computed in ball
arithmetic from the exact entries of A. If K(Y) lies in the interior of Y:

* g maps the box Y into itself, so (Brouwer) it has a fixed point u* in K(Y);
* the affine map u -> -R r + (I - R C(u*)) u, C(u*) = C - y* e_k^T, maps Y into int(Y) as well
  (it is enclosed by K), so I - R C(u*) is a contraction in the norm whose unit ball is Y - Y,
  hence R C(u*) and with it R are nonsingular, and R f(u*) = 0 gives f(u*) = 0.

So A x* = λ* x* with x*_k = 1 and λ* ∈ λ~ + K(Y)_k: an eigenvalue of A lies in the enclosure.
(Complex boxes are boxes of R^2n: real and imaginary parts are checked separately.)

For small matrices whose eigenvalue is multiple or badly conditioned, where Krawczyk's test
fails, the roots of the exact characteristic polynomial det(sI - A) (fmpq_mat.charpoly) are
enclosed by arb's polynomial root isolation, which handles multiple roots.
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

# the dense R and the product R·C cost O(n^3) in ball arithmetic (a complex eigenvalue about twice a
# real one: two real products), seconds at a few hundred states and growing with the cube.
# Larger networks get the float eigenvalue only
MAX_STATES = 1500
# the exact characteristic polynomial and its root enclosures get expensive fast (Fractions grow
# with the degree): the fallback for small matrices only
CHARPOLY_MAX = 100
KRAWCZYK_ITERATIONS = 12
NEWTON_STEPS = 3
# |Im λ~| below this (relative) means the eigenvalue is taken as real and checked in real arithmetic
REAL_TOL = 1e-12
PRECISIONS = (53, 106)


@dataclass
class EigenvalueEnclosure:
    real: object          # flint.arb: contains Re λ of an eigenvalue λ of the exact matrix
    imag: object          # flint.arb: contains Im λ (exactly 0 when proved real)
    method: str

    @property
    def proves_unstable(self) -> bool:
        return bool(self.real > 0)   # arb comparison: True only when the whole ball is > 0

    def to_json(self) -> dict:
        return {"real": self.real.str(17, radius=True), "imag": self.imag.str(17, radius=True),
                "method": self.method}


def enclose_eigenvalue(entries: dict[tuple[int, int], Fraction], n: int, value: complex,
                       vector: np.ndarray) -> tuple[EigenvalueEnclosure | None, str]:
    """An enclosure of an eigenvalue of the matrix with these exact entries near ``value``, or None
    with the reason why none was proved."""
    if n > MAX_STATES:
        return None, f"{n} states: more than the {MAX_STATES} the ball-arithmetic proof handles"
    dense = np.zeros((n, n))
    for (i, j), v in entries.items():
        dense[i, j] = float(v)
    refined = _newton(dense, complex(value), np.asarray(vector, dtype=complex))
    if refined is None:
        reason = "the eigenvector correction system is singular (a multiple or defective eigenvalue?)"
    else:
        lam, x, k = refined
        for prec in PRECISIONS:
            found = _krawczyk(entries, dense, lam, x, k, prec)
            if found is not None:
                return found, ""
        reason = "the Krawczyk test did not close (an ill-conditioned or multiple eigenvalue?)"
    if n <= CHARPOLY_MAX:
        found = _characteristic_roots(entries, n, complex(value))
        if found is not None:
            return found, ""
    return None, reason


def _newton(dense: np.ndarray, lam: complex, x: np.ndarray):
    """A few float Newton steps on (λ, x) with x_k = 1: an accurate start for the Krawczyk test."""
    n = dense.shape[0]
    k = int(np.argmax(np.abs(x)))
    if abs(x[k]) == 0:
        return None
    x = x / x[k]
    real = abs(lam.imag) <= REAL_TOL * max(1.0, abs(lam))
    if real:
        lam, x = complex(lam.real), x.real.astype(complex)
    x[k] = 1.0
    for _ in range(NEWTON_STEPS):
        C = dense - lam * np.eye(n)
        C[:, k] = -x
        try:
            u = np.linalg.solve(C, -(dense @ x - lam * x))
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(u)):
            return None
        lam = lam + u[k]
        u[k] = 0.0
        x = x + u
    if real:
        return float(lam.real), x.real.copy(), k
    return lam, x, k


def _krawczyk(entries, dense, lam, x, k: int, prec: int) -> EigenvalueEnclosure | None:
    import flint

    real = isinstance(lam, float)
    n = dense.shape[0]
    C = dense - lam * np.eye(n)
    C[:, k] = -x
    try:
        R = np.linalg.inv(C)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(R)):
        return None
    Mat = flint.arb_mat if real else flint.acb_mat
    scalar = flint.arb if real else flint.acb
    old_prec = flint.ctx.prec
    flint.ctx.prec = prec
    try:
        A = flint.arb_mat(n, n)
        for (i, j), v in entries.items():
            A[i, j] = flint.arb(flint.fmpq(v.numerator, v.denominator))
        lam_ball = scalar(lam)
        x_ball = Mat([[scalar(xi)] for xi in x.tolist()])
        residual = Mat(A) * x_ball - x_ball * lam_ball
        # R C, column by column: R A' - λ~ R (A' is A with column k zeroed), and column k is -R x~.
        # A is real, so a complex R is multiplied as two real matrices (a third of acb_mat's cost).
        A_zeroed = flint.arb_mat(A)
        for i in range(n):
            A_zeroed[i, k] = 0
        if real:
            Rb = flint.arb_mat(R.tolist())
            RA = Rb * A_zeroed
        else:
            R_re, R_im = flint.arb_mat(R.real.tolist()), flint.arb_mat(R.imag.tolist())
            unit = flint.acb(0, 1)
            Rb = flint.acb_mat(R_re) + flint.acb_mat(R_im) * unit
            RA = flint.acb_mat(R_re * A_zeroed) + flint.acb_mat(R_im * A_zeroed) * unit
        G = Rb * lam_ball - RA                         # -(R C) off column k
        minus_R_x = -(Rb * x_ball)
        for i in range(n):
            G[i, k] = -minus_R_x[i, 0]
            G[i, i] += 1                               # G = I - R C
        z = -(Rb * residual)
        box = z
        for _ in range(KRAWCZYK_ITERATIONS):
            Y = _inflated(box, real)
            Yv = Mat(Y)
            Yv[k, 0] = 0
            K = z + G * Y + Rb * (Yv * Y[k, 0])
            if all(_inside(K[i, 0], Y[i, 0], real) for i in range(n)):
                eigenvalue = lam_ball + K[k, 0]
                method = f"Krawczyk eigenpair, {'real' if real else 'complex'}, {prec} bits"
                if real:
                    return EigenvalueEnclosure(eigenvalue, flint.arb(0), method)
                return EigenvalueEnclosure(eigenvalue.real, eigenvalue.imag, method)
            box = K
        return None
    finally:
        flint.ctx.prec = old_prec


def _inflated(box, real: bool):
    """Epsilon-inflation: each ball widened, so that the next K can fall strictly inside."""
    import flint

    out = type(box)(box)
    for i in range(box.nrows()):
        v = box[i, 0]
        out[i, 0] = _widen(v) if real else flint.acb(_widen(v.real), _widen(v.imag))
    return out


def _widen(b):
    import flint
    mid, rad = b.mid(), b.rad()
    return flint.arb(mid, rad * 1.25 + abs(mid) * 1e-3 + flint.arb(2) ** -1000)


def _inside(inner, outer, real: bool) -> bool:
    if real:
        return bool(outer.contains_interior(inner))
    return bool(outer.real.contains_interior(inner.real) and outer.imag.contains_interior(inner.imag))


def _characteristic_roots(entries, n: int, value: complex) -> EigenvalueEnclosure | None:
    """The exact characteristic polynomial's roots, enclosed by arb (multiple roots included): a
    root proved right of the imaginary axis if there is one, else the root nearest ``value``."""
    import flint

    A = flint.fmpq_mat(n, n)
    for (i, j), v in entries.items():
        A[i, j] = flint.fmpq(v.numerator, v.denominator)
    roots = [root for root, _multiplicity in A.charpoly().complex_roots()]
    if not roots:
        return None
    right = [r for r in roots if r.real > 0]
    nearest = min(right or roots, key=lambda r: abs(complex(r.mid()) - value))
    return EigenvalueEnclosure(nearest.real, nearest.imag, "roots of the exact characteristic polynomial (arb)")
