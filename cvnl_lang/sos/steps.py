"""The three SOS programs of the expanding-interior method (Jarvis-Wloszek; Topcu, Packard and
Seiler), each linear once the other factor is fixed:

* γ-step (V fixed):  max γ  s.t.  (V - γ) s2 - ∇V·f - l2  SOS,  s2 SOS  [+ box: g_k - s3k (γ - V) SOS]
  i.e. {V ≤ γ} \\ {0} ⊂ {∇V·f < 0} (and {V ≤ γ} ⊂ box, g_k ≥ 0 describing the box);
* β-step (V, γ fixed): max β  s.t.  γ - V - (β - p) s1  SOS,  s1 SOS   i.e. {p ≤ β} ⊂ {V ≤ γ};
* V-step (s1, s2, s3k, γ fixed): max β over V and β with the same constraints and V - l1 SOS.

γ and β enter as CVXPY parameters, so each bisection compiles its SDP once.
All polynomials here are in the solver's scaled coordinates (see expanding_interior).
"""
from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp

from cvnl_lang.sos import numpoly as npl
from cvnl_lang.sos.numpoly import NumPoly
from cvnl_lang.sos.sdp import LinearPolynomial, SOSProgram


@dataclass
class Problem:
    """Everything the steps share, in scaled coordinates."""

    n: int
    field: list[NumPoly]
    shape: NumPoly                # p
    box: list[NumPoly]            # g_k >= 0 on the box; [] for no box
    degree: int
    multiplier_degree: int
    eps: float = 1e-6             # l_i = eps |x|^2 keeps V and -∇V·f strictly positive

    @property
    def l_quadratic(self) -> NumPoly:
        return {tuple(2 * int(i == k) for i in range(self.n)): self.eps for k in range(self.n)}

    def multiplier_basis(self, with_constant: bool) -> list:
        half = self.multiplier_degree // 2
        return npl.monomials(self.n, 0 if with_constant else 1, half)

    def v_basis(self) -> list:
        return npl.monomials(self.n, 2, self.degree)


@dataclass
class Multipliers:
    s1: NumPoly | None = None
    s2: NumPoly | None = None
    s3: list[NumPoly] | None = None


def bisect(feasible, guess: float, rel_tol: float, max_high: float, min_low: float):
    """Largest t with feasible(t), to relative accuracy ``rel_tol``.

    The bracket starts at ``guess`` (the previous iterate's value, usually within a few percent
    of the answer) and widens geometrically, so a bisection costs about log2(0.25/rel_tol)
    solves. Returns (t, value of the feasible call at t), (None, None) when nothing down to
    ``min_low`` is feasible, or max_high when everything up to it is.
    Feasibility is assumed monotone in t (true for these programs up to solver accuracy)."""
    low, best, high = None, None, None
    found = feasible(guess)
    if found is not None:
        low, best, factor = guess, found, 1.25
        while high is None:
            if low >= max_high:
                return low, best
            t = min(low * factor, max_high)
            found = feasible(t)
            if found is None:
                high = t
            else:
                low, best, factor = t, found, factor * factor
    else:
        high, factor = guess, 0.8
        while low is None:
            t = high * factor
            if t < min_low:
                return None, None
            found = feasible(t)
            if found is None:
                high, factor = t, factor * factor
            else:
                low, best = t, found
    while high - low > rel_tol * high:
        mid = 0.5 * (low + high)
        found = feasible(mid)
        if found is None:
            high = mid
        else:
            low, best = mid, found
    return low, best


def gamma_step(problem: Problem, v: NumPoly, rel_tol: float, start: float):
    """Largest γ with {V ≤ γ} in the decrease region (and the box); returns (γ, Multipliers)."""
    prog = SOSProgram(problem.n)
    gamma = cp.Parameter(nonneg=True)
    s2 = prog.sos_polynomial("s2", problem.multiplier_basis(with_constant=False))
    decrease = (s2.times(v) - LinearPolynomial.constant(npl.lie_derivative(v, problem.field))
                - LinearPolynomial.constant(problem.l_quadratic))
    prog.require_sos("decrease", [(decrease, None), (-s2, gamma)])
    box_multipliers = []
    for k, g in enumerate(problem.box):
        s3 = prog.sos_polynomial(f"s3_{k}", problem.multiplier_basis(with_constant=True))
        box_multipliers.append(s3)
        prog.require_sos(f"box_{k}", [(LinearPolynomial.constant(g) + s3.times(v), None),
                                      (-s3, gamma)])

    def feasible(value: float):
        gamma.value = value
        if not prog.solve():
            return None
        vals = prog.values()
        return Multipliers(s2=s2.value(vals), s3=[s.value(vals) for s in box_multipliers])

    return bisect(feasible, start, rel_tol, max_high=start * 1e6, min_low=start * 1e-9)


def beta_step(problem: Problem, v: NumPoly, gamma: float, rel_tol: float, start: float):
    """Largest β with {p ≤ β} ⊂ {V ≤ γ}; returns (β, Multipliers with s1)."""
    prog = SOSProgram(problem.n)
    beta = cp.Parameter(nonneg=True)
    s1 = prog.sos_polynomial("s1", problem.multiplier_basis(with_constant=True))
    zero = (0,) * problem.n
    fixed = LinearPolynomial.constant(npl.add({zero: gamma}, npl.scale(v, -1.0)))
    prog.require_sos("contain", [(fixed + s1.times(problem.shape), None), (-s1, beta)])

    def feasible(value: float):
        beta.value = value
        if not prog.solve():
            return None
        return Multipliers(s1=s1.value(prog.values()))

    return bisect(feasible, start, rel_tol, max_high=start * 1e6, min_low=start * 1e-9)


def v_step(problem: Problem, gamma: float, mult: Multipliers):
    """New V maximising β with the multipliers fixed; returns (β, V) or (None, None)."""
    prog = SOSProgram(problem.n)
    v = prog.coefficient_polynomial("V", problem.v_basis())
    beta_var, beta = prog.scalar("beta")
    zero = (0,) * problem.n
    l2 = LinearPolynomial.constant(problem.l_quadratic)
    prog.require_sos("positive", [(v - l2, None)])
    contain = (LinearPolynomial.constant({zero: gamma}) - v - beta.times(mult.s1)
               + LinearPolynomial.constant(npl.mul(problem.shape, mult.s1)))
    prog.require_sos("contain", [(contain, None)])
    decrease = (v.times(mult.s2) - LinearPolynomial.constant(npl.scale(mult.s2, gamma))
                - v.lie_derivative(problem.field) - l2)
    prog.require_sos("decrease", [(decrease, None)])
    for k, (g, s3) in enumerate(zip(problem.box, mult.s3 or [])):
        box = (LinearPolynomial.constant(npl.add(g, npl.scale(s3, -gamma))) + v.times(s3))
        prog.require_sos(f"box_{k}", [(box, None)])
    if not prog.solve(cp.Maximize(beta_var[0])):
        return None, None
    vals = prog.values()
    return float(vals["beta"][0]), v.value(vals)
