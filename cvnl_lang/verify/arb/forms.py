"""Affine forms over a batch of leaf boxes, in arb ball arithmetic (one object array per part).

A batch holds B leaves of one obligation. Leaf j is written x_k = m_kj + h_kj u_k with |u_k| <= 1,
where m is an exact point and h an exact upper bound of the half-width, so every point of the
leaf is some u in [-1, 1]^n. A form (c, g, r) of a function phi over the batch holds arb balls
in object arrays -- c and r of shape (B,), g of shape (n, B) -- and means: at every point of
leaf j, phi = c* + sum_k g*_k u_k + e for some c* in c_j, g*_k in g_kj and |e| <= sup r_j.

Ball coefficients are allowed: every rule below holds for each choice of points inside them
(linear combinations and products enclose all of them), and a nonlinear function is expanded
around an exact point only. Remainders are read by their upper end ("sup r"): sums and products
of balls contain the sums and products of their upper ends, so a remainder built from upper
bounds of non-negative quantities bounds their combination. The range of phi on leaf j is inside
c_j +- (sum_k |g_kj| + r_j).

Elementwise operations on object arrays let numpy run the loop over leaves in C while every
arithmetic step is an arb operation: no float ever enters an enclosure.
"""
from __future__ import annotations

import flint
import numpy as np

arb = flint.arb
ZERO, ONE = arb(0), arb(1)
UNIT = arb(0, 1)            # a ball containing [-1, 1]


class Batch:
    """The leaf boxes of one batch: exact centres m, half-width bounds h and the boxes as balls,
    each (n, B)."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray):
        n, B = lo.shape[1], lo.shape[0]
        self.n, self.size = n, B
        self.m = np.empty((n, B), dtype=object)
        self.h = np.empty((n, B), dtype=object)
        self.box = np.empty((n, B), dtype=object)
        for k in range(n):
            for j in range(B):
                a, b = arb(float(lo[j, k])), arb(float(hi[j, k]))
                mid = arb(((a + b) / 2).mid())
                self.m[k, j] = mid
                self.h[k, j] = (b - mid).upper().max((mid - a).upper())
                self.box[k, j] = a.union(b)

    def zeros(self, shape=None) -> np.ndarray:
        return np.full(shape if shape is not None else self.size, ZERO, dtype=object)


_min = np.frompyfunc(arb.min, 2, 1)
_max = np.frompyfunc(arb.max, 2, 1)


class Form:
    """(c, g, r) as above, and optionally X: balls that contain phi's range on each leaf (interval
    arithmetic alongside the forms, for the arithmetic nodes; the ranges reported meet both)."""
    __slots__ = ("c", "g", "r", "X")

    def __init__(self, c: np.ndarray, g: np.ndarray, r: np.ndarray, X: np.ndarray | None = None):
        self.c, self.g, self.r, self.X = c, g, r, X

    def width(self) -> np.ndarray:
        """sum_k |g_k| + r: bounds |phi - c| over each leaf."""
        return np.abs(self.g).sum(axis=0) + self.r

    def range(self) -> np.ndarray:
        """Balls containing phi's range on each leaf."""
        return self.X if self.X is not None else self.c + self.width() * UNIT

    def upper(self) -> np.ndarray:
        """Balls whose upper ends bound phi above on each leaf."""
        u = self.c + self.width()
        return u if self.X is None else _min(u, self.X)

    def lower(self) -> np.ndarray:
        """Balls whose lower ends bound phi below on each leaf."""
        v = self.c - self.width()
        return v if self.X is None else _max(v, self.X)


class Constant:
    """A value that is the same ball on every leaf (numbers, pi, e)."""
    __slots__ = ("value",)

    def __init__(self, value: arb):
        self.value = value

    def form(self, batch: Batch) -> Form:
        return Form(np.full(batch.size, self.value, dtype=object), batch.zeros((batch.n, batch.size)), batch.zeros())


def variable(batch: Batch, k: int) -> Form:
    g = batch.zeros((batch.n, batch.size))
    g[k] = batch.h[k]
    return Form(batch.m[k].copy(), g, batch.zeros(), batch.box[k])


def as_form(v, batch: Batch) -> Form:
    return v.form(batch) if isinstance(v, Constant) else v


def _both_ranges(a: Form, b: Form):
    """Both operands' range balls when either carries intervals, else None."""
    if a.X is None and b.X is None:
        return None
    return a.range(), b.range()


def add(a, b, batch: Batch):
    if isinstance(a, Constant) and isinstance(b, Constant):
        return Constant(a.value + b.value)
    if isinstance(a, Constant):
        a, b = b, a
    if isinstance(b, Constant):
        return Form(a.c + b.value, a.g, a.r, None if a.X is None else a.X + b.value)
    ranges = _both_ranges(a, b)
    return Form(a.c + b.c, a.g + b.g, a.r + b.r, None if ranges is None else ranges[0] + ranges[1])


def mul(a, b, batch: Batch):
    """a b = ca cb + (ca gb + cb ga).u + e, |e| <= |ca| rb + |cb| ra + wa wb (w: the widths)."""
    if isinstance(a, Constant) and isinstance(b, Constant):
        return Constant(a.value * b.value)
    if isinstance(a, Constant):
        a, b = b, a
    if isinstance(b, Constant):
        s = b.value
        return Form(a.c * s, a.g * s, a.r * abs(s), None if a.X is None else a.X * s)
    r = np.abs(a.c) * b.r + np.abs(b.c) * a.r + a.width() * b.width()
    ranges = _both_ranges(a, b)
    return Form(a.c * b.c, a.g * b.c + b.g * a.c, r, None if ranges is None else ranges[0] * ranges[1])


def _even_power(X: arb, n: int) -> arb:
    """The range of t**n, n even, for t in X: from |X|'s endpoints (a ball power would dip below 0)."""
    return (X.abs_lower() ** n).union(X.abs_upper() ** n)


_even_power_u = np.frompyfunc(_even_power, 2, 1)


def power(a, n: int, batch: Batch):
    """a**n for an integer n >= 1, by repeated squaring (each step the product rule); an even
    power's range also from the interval of a (it is never negative)."""
    if isinstance(a, Constant):
        return Constant(a.value ** n)
    out, base = None, a
    k = n
    while True:
        if k & 1:
            out = base if out is None else mul(out, base, batch)
        k >>= 1
        if not k:
            break
        base = mul(base, base, batch)
    X = _even_power_u(a.range(), n) if n % 2 == 0 else (None if a.X is None else a.X ** n)
    return Form(out.c, out.g, out.r, X)


_mid = np.frompyfunc(arb.mid, 1, 1)


def _hull(p: arb, w: arb, X) -> arb:
    """A ball containing every point between p and a value of the argument: p +- w, cut to the
    argument's range X when known (p itself is kept: the mean value point lies between)."""
    H = p + w * UNIT
    if X is None:
        return H
    try:
        return p.union(H.intersection(X))
    except ValueError:    # disjoint enclosures of one value are impossible; keep the wider one
        return H


_hull_u = np.frompyfunc(_hull, 3, 1)


def unary(a, phi, dphi, batch: Batch):
    """phi(a) by the mean-value theorem around the exact point p = mid(c):
    phi(a) = phi(p) + D (a - p) with D = phi' somewhere on the hull, enclosed by the ball dphi(H)
    (H: p +- w, cut to a's range); so the form is (phi(p), D g, |D| (r + |c - p|)), and phi(H)
    encloses the range. phi and dphi return NaN balls off their domain, and a NaN enclosure
    passes no test."""
    if isinstance(a, Constant):
        return Constant(phi(a.value))
    p = _mid(a.c)
    off = np.abs(a.c - p)
    w = np.abs(a.g).sum(axis=0) + a.r + off
    H = _hull_u(p, w, np.full(p.shape, None, dtype=object) if a.X is None else a.X)
    D = _call(dphi, H)
    return Form(_call(phi, p), a.g * D, np.abs(D) * (a.r + off), _call(phi, H))


def _call(fn, x: np.ndarray) -> np.ndarray:
    out = np.empty(x.shape, dtype=object)
    flat, src = out.reshape(-1), x.reshape(-1)
    for j in range(src.size):
        flat[j] = fn(src[j])
    return out
