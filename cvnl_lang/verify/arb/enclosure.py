"""A validated enclosure of an ODE's trajectory from a point, around a float proposal (arb balls).

Given x' = F(x) with x(0) = p_0 exactly and float points p_1, ..., p_N at times k h, let p(t) be
their piecewise-linear interpolant. On step k (t in [t_k, t_k + h]) p(t) lies in the hull S_k of
p_k and p_{k+1}, and its defect d = p' - F(p) lies in s_k - F(S_k), s_k = (p_{k+1} - p_k) / h.
In the norm ||e||_T = ||T e||_2 (T invertible) the error e = x - p obeys

    D+ ||e|| <= l ||e|| + delta,    delta >= ||T d||,

while x and p stay in a convex set Z on which l bounds the logarithmic norm
mu_T(J) = lambda_max(sym(T J T^-1)) of every matrix in the hull of the Jacobians J(Z) (the mean
value theorem's averaged Jacobian is one of them; Gershgorin's bound on the symmetric part of the
ball matrix T J(Z) T^-1 bounds them all). So with E_k >= ||e(t_k)|| and Z_k = S_k + the box that
holds {||e||_T <= r}, i.e. |e_i| <= r w_i with w_i = ||row i of T^-1||_2,

    ||e(t)|| <= (E_k + delta_k h) exp(max(l_k, 0) h) =: E_{k+1} on the step,

provided E_{k+1} < r (continuity: the error cannot reach r before the bound does). The true state
then lies in B_k = S_k + [-E_{k+1} w_i, E_{k+1} w_i] for every t in the step. ``enclose`` walks the
steps and stops at the first whose box fails the caller's test: every earlier box passed it.
Every quantity is an arb ball; the proposal's floats and T's entries are exact binary numbers.
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Callable

import flint
import numpy as np
import sympy as sp

from cvnl_lang import functions

from .elementary import NAN, RULES, imono, imul, ipow

arb = flint.arb
arb_mat = flint.arb_mat
PREC = 106


class Straight:
    """Sympy expressions in ``variables`` compiled once into a straight-line program of ball
    operations (shared subexpressions computed once); ``run`` encloses all of them over a box."""

    def __init__(self, variables, exprs):
        flint.ctx.prec = PREC
        self.index = {v: k for k, v in enumerate(variables)}
        self.ops: list[tuple] = []
        self.memo: dict = {}
        self.roots = [self._build(sp.sympify(e)) for e in exprs]

    def _emit(self, key, op) -> int:
        self.ops.append(op)
        self.memo[key] = len(self.ops) - 1
        return self.memo[key]

    def _build(self, e) -> int:
        if e in self.memo:
            return self.memo[e]
        if isinstance(e, sp.Symbol):
            if e not in self.index:
                raise ValueError(f"{e} is not a state of the system")
            return self._emit(e, ("var", self.index[e]))
        if isinstance(e, sp.Rational):
            return self._emit(e, ("const", arb(flint.fmpq(int(e.p), int(e.q)))))
        if isinstance(e, sp.Add):
            return self._emit(e, ("add", [self._build(a) for a in e.args]))
        if isinstance(e, sp.Mul):
            return self._emit(e, ("mul", [self._build(a) for a in e.args]))
        if isinstance(e, sp.Pow) and isinstance(e.exp, sp.Integer):
            return self._emit(e, ("pow", self._build(e.base), int(e.exp)))
        name = functions.needs_name(type(e))
        if name is not None and len(e.args) == 1:
            return self._emit(e, ("fn", self._build(e.args[0]), RULES[name]))
        raise ValueError(f"no ball rule for {e}")

    def run(self, X: list) -> list:
        vals: list = []
        for op in self.ops:
            kind = op[0]
            if kind == "var":
                vals.append(X[op[1]])
            elif kind == "const":
                vals.append(op[1])
            elif kind == "add":
                out = vals[op[1][0]]
                for k in op[1][1:]:
                    out = out + vals[k]
                vals.append(out)
            elif kind == "mul":
                out = vals[op[1][0]]
                for k in op[1][1:]:
                    out = imul(out, vals[k])
                vals.append(out)
            elif kind == "pow":
                B, p = vals[op[1]], op[2]
                if p >= 0:
                    vals.append(ipow(B, p) if p > 1 else (B if p == 1 else arb(1)))
                else:
                    P = ipow(B, -p) if p < -1 else B
                    vals.append(NAN if P.contains(0) else 1 / P)
            else:
                rule = op[2]
                A = vals[op[1]]
                vals.append(NAN if not A.is_finite() else (imono(A, rule.phi) if rule.mono else rule.phi(A)))
        return [vals[r] for r in self.roots]


@dataclass
class Enclosure:
    steps_passed: int            # boxes B_0 .. B_{steps_passed - 1} passed the test
    stop: str                    # why the walk stopped
    errors: list                 # E_1 .. (upper bounds, floats) of the steps walked
    boxes: list                  # the passed boxes' (lo, hi) float bounds, for plots and tests


def _upper(b: arb) -> float:
    """A float >= every point of the ball (float() of arb rounds to nearest: step up if needed)."""
    u = b.upper()
    f = float(u)
    return f if arb(f) >= u else float(np.nextafter(f, np.inf))


def _norm_upper(vec) -> arb:
    """An exact upper bound of the 2-norm of every vector in the balls ``vec`` (squares of the
    balls' largest absolute values: a ball around 0 squared by itself would dip below 0)."""
    top = [arb(_upper(abs(x))) for x in vec]
    return arb(_upper(sum((t * t for t in top), arb(0)).sqrt()))


def _mat(rows) -> arb_mat:
    return arb_mat([[arb(float(x)) for x in row] for row in rows])


def enclose(variables, field, jacobian, T, h: Fraction, points: np.ndarray,
            accept: Callable[[list], str | None]) -> Enclosure:
    """Walk the proposal ``points`` (rows p_0 .. p_N, p_0 the exact start) of x' = ``field`` (sympy
    expressions in ``variables``; ``jacobian`` their matrix of partial derivatives) with step h and
    the norm of T (rows of floats); ``accept(box)`` gets each step's enclosing box (a list of arb
    balls) and returns None when it passes, else why not. Stops at the first failure."""
    flint.ctx.prec = PREC
    n = len(variables)
    F = Straight(variables, list(field))
    nonzero = [(i, j) for i in range(n) for j in range(n) if sp.expand(jacobian[i, j]) != 0]
    J = Straight(variables, [jacobian[i, j] for i, j in nonzero])
    Tm = _mat(T)
    Ti = Tm.inv()                  # a ball enclosure of T's inverse (arb: rigorous)
    # exact upper bounds of ||row i of T^-1||_2
    w = [_norm_upper([Ti[i, j] for j in range(n)]) for i in range(n)]
    hb = arb(flint.fmpq(h.numerator, h.denominator))
    E = arb(0)
    ell_guess = 0.0
    errors, boxes = [], []
    P = [[arb(float(x)) for x in row] for row in points]
    for k in range(len(points) - 1):
        a, b = P[k], P[k + 1]
        S = [arb.union(x, y) for x, y in zip(a, b)]
        slope = [(y - x) / hb for x, y in zip(a, b)]
        d = [s - f for s, f in zip(slope, F.run(S))]
        if not all(x.is_finite() for x in d):
            return Enclosure(k, f"step {k}: the field is not finite on the segment", errors, boxes)
        Td = Tm * arb_mat([[x] for x in d])
        delta = _norm_upper([Td[i, 0] for i in range(n)])
        base = E + delta * hb
        r = base * (arb(max(ell_guess, 0.0)) * hb).exp() * 2 + arb(2) ** -60
        for _ in range(12):
            Z = [x + arb(0, _upper(r * wi)) for x, wi in zip(S, w)]
            vals = J.run(Z)
            Jm = arb_mat(n, n)
            for (i, j), v in zip(nonzero, vals):
                Jm[i, j] = v
            A = Tm * Jm * Ti
            ell = max(_upper((A[i, i] + A[i, i]) / 2 + sum((abs((A[i, j] + A[j, i]) / 2) for j in range(n) if j != i),
                                                       arb(0))) for i in range(n))
            if not np.isfinite(ell):
                return Enclosure(k, f"step {k}: the Jacobian is not finite on the tube", errors, boxes)
            E_next = base * (arb(max(ell, 0.0)) * hb).exp()
            if E_next < r:
                break
            r = r * 4
        else:
            return Enclosure(k, f"step {k}: the error bound does not close (it grows faster than the tube)",
                             errors, boxes)
        ell_guess = ell
        E = arb(_upper(E_next))
        box = [x + arb(0, _upper(E * wi)) for x, wi in zip(S, w)]
        why = accept(box)
        if why is not None:
            return Enclosure(k, f"step {k} (t = {float(h) * k:.6g} s): {why}", errors, boxes)
        errors.append(_upper(E))
        boxes.append([(float(x.lower()), float(x.upper())) for x in box])
    return Enclosure(len(points) - 1, "the proposal ended", errors, boxes)


def region_test(variables, V: sp.Expr, level: Fraction, box: dict) -> Callable[[list], str | None]:
    """``accept`` for R = {x in D : V(x) <= level}: the box inside D and V's enclosure <= level."""
    Vp = Straight(variables, [V])
    c = arb(flint.fmpq(level.numerator, level.denominator))
    lo = [arb(flint.fmpq(box[v][0].numerator, box[v][0].denominator)) for v in variables]
    hi = [arb(flint.fmpq(box[v][1].numerator, box[v][1].denominator)) for v in variables]

    def accept(B: list) -> str | None:
        for v, x, a, b in zip(variables, B, lo, hi):
            if not (x.lower() >= a and x.upper() <= b):
                return f"{v} may leave D"
        (val,) = Vp.run(B)
        if not val.upper() <= c:
            return f"V may exceed the level (up to {float(val.upper()):.6g} > {float(c):.6g})"
        return None
    return accept
