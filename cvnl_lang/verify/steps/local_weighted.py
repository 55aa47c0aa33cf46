"""Step 1 in the P-weighted norms: gains that do not pay for the condition number of P_i.

With w_i = sqrt(V_i) = ||P_i^(1/2) x_i|| and x_i' = A_i x_i + g_i(x_i) + sum_j G_ij(x_i, x_j), on the
convex set prod_i {V_i <= c_i} (inside the domains):

    dV_i/dt = -x_i'Q~_i x_i + 2 x_i'P_i g_i + 2 sum_j x_i'P_i (G_ij - C_ij x_i),
    Q~_i = -(A~_i'P_i + P_i A~_i),  A~_i = A_i + sum_j C_ij,  C_ij = D_{x_i}G_ij(0, 0)
    -x_i'Q~_i x_i <= -mu_i V_i                      (Q~_i - mu_i P_i >= 0, checked exactly; mu_i may be < 0)
    2 x_i'P_i g_i <= 2 rho_i V_i                    (g_i(x) = int_0^1 Dg_i(s x) x ds)
    2 x_i'P_i (G_ij - C_ij x_i) <= 2 w_i (a_ij w_i + b_ij w_j)   (G_ij(0, 0) = 0, mean value on the segment)

with rho_i, a_ij, b_ij upper bounds of the sups of ||P_i^(1/2) Dg_i P_i^(-1/2)||, ||P_i^(1/2) (D_{x_i}G_ij -
C_ij) P_i^(-1/2)|| and ||P_i^(1/2) D_{x_j}G_ij P_j^(-1/2)|| (Frobenius, each a certified sup: compiler/
passes/weighted_norms.py). Keeping C_ij x_i in the linear part keeps its sign: a diffusive or power-flow
coupling damps its own target. Dividing by 2 w_i:

    dw_i/dt <= (-mu_i/2 + rho_i + sum_j a_ij) w_i + sum_j b_ij w_j = (Λ' w)_i.

Λ' is Metzler, so a p > 0 with Λ'p < 0 and p_i^2 <= c_i makes prod {w_i <= p_i} = prod {V_i <= p_i^2}
invariant and attracted to the origin (max_i w_i / p_i decreases exponentially). Against the paper's
bounds (chain.py): the decay is mu_i = lambda_min(P^(-1/2) Q P^(-1/2)) instead of lambda_min(Q)/lambda_max(P),
and a coupling costs its gain in the weighted norms instead of r_ij/lambda_min(P): on a lightly damped
oscillator (cond(P) 10-100) this is the difference between certified and not; on two scalar subsystems
z' = -z - z^3 + k z_j it certifies k < 1 (the true bound) instead of k < 2/3.
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import sympy as sp

from cvnl_lang.compiler.passes.weighted_norms import own_linear_part
from cvnl_lang.compiler.rational import sqrt_upper, to_fraction
from cvnl_lang.verify.check.linalg import is_psd
from cvnl_lang.verify.steps.local import LocalResult, decide_sups, eigen_bounds
from cvnl_lang.verify.steps.mmatrix import find_p, is_certified


def decay_rate(P: sp.Matrix, Q: sp.Matrix) -> Fraction | None:
    """A rational mu close below lambda_min(P^-1 Q) (of either sign) with Q - mu P >= 0 exactly;
    None if none is found."""
    Pf = np.array(P.tolist(), dtype=float)
    Qf = np.array(Q.tolist(), dtype=float)
    try:
        from scipy.linalg import eigh
        mu_float = float(eigh(Qf, Pf, eigvals_only=True).min())
    except (ValueError, np.linalg.LinAlgError):
        return None
    Pq = [[to_fraction(v) for v in row] for row in P.tolist()]
    Qq = [[to_fraction(v) for v in row] for row in Q.tolist()]
    for slack in (1e-12, 1e-9, 1e-6, 1e-3, 0.5):
        mu = Fraction(mu_float - slack * max(abs(mu_float), 1e-3)).limit_denominator(10 ** 12)
        if is_psd([[q - mu * p for q, p in zip(qr, pr)] for qr, pr in zip(Qq, Pq)]):
            return mu
    return None


def sqrt_lower(x: Fraction) -> Fraction:
    """A rational r <= sqrt(x), close to it."""
    if x <= 0:
        return Fraction(0)
    r = Fraction(float(x) ** 0.5).limit_denominator(10 ** 12)
    while r * r > x:
        r = r * (1 - Fraction(1, 10 ** 9))
    return r


_DECAY_CACHE: dict[tuple, Fraction | None] = {}


def coupled_Q(der, n: str) -> sp.Matrix:
    """Q~_i = -(A~_i'P_i + P_i A~_i) with A~_i = A_i + sum_j C_ij (weighted_norms.own_linear_part)."""
    d = der.subsystems[n]
    C = sp.zeros(len(d.symbols), len(d.symbols))
    for (t, _s), cd in der.couplings.items():
        if t == n:
            C += own_linear_part(cd, len(d.symbols))
    return d.Q - (C.T * d.P + d.P * C)


def _decay(der, n: str) -> Fraction | None:
    d = der.subsystems[n]
    Q = coupled_Q(der, n)
    if not all(isinstance(v, sp.Rational) for v in Q):
        return None
    key = (tuple(d.P), tuple(Q))
    if key not in _DECAY_CACHE:
        _DECAY_CACHE[key] = decay_rate(d.P, Q)
    return _DECAY_CACHE[key]


def network_local_weighted(ctx, c: dict[str, Fraction], p_hint: dict[str, Fraction] | None = None) -> LocalResult:
    """rho_i, a_ij, b_ij for the levels c (one batch of sups), then Λ' and p (see the module doc).
    The result's ``p`` is in V units (p_w^2), as Step 1's levels are everywhere else."""
    with ctx.ledger.recording() as rec:
        res = _weighted(ctx, c, p_hint)
    res.entries = rec.entries
    return res


def _weighted(ctx, c, p_hint):
    der = ctx.der
    names = [s.name for s in ctx.ir.subsystems]
    sups = decide_sups(ctx, "weighted", c)
    if sups is None:
        return LocalResult(False, c, None, form="weighted")
    own, totals = sups
    rho = {n: sqrt_upper(own[n]) for n in names}
    a = {key: sqrt_upper(totals.get((key, "own"), Fraction(0))) for key in der.couplings}
    b = {key: sqrt_upper(totals.get((key, "other"), Fraction(0))) for key in der.couplings}
    mu = {n: _decay(der, n) for n in names}
    if any(v is None for v in mu.values()):
        return LocalResult(False, c, None, form="weighted")
    lam = build_lambda_weighted(names, mu, rho, a, b)
    cw = [sqrt_lower(c[n]) for n in names]
    p_w = None
    if p_hint is not None and set(p_hint) == set(names):
        hint = [sqrt_lower(Fraction(p_hint[n])) for n in names]
        p_w = hint if is_certified(lam, hint, cw) else None
    p_w = p_w or find_p(lam, cw)
    # the eigenvalue bounds are not in Λ' but certify the isolated local levels Step 1 starts from
    bounds = eigen_bounds(ctx, names)
    return LocalResult(p_w is not None, c, {n: v * v for n, v in zip(names, p_w)} if p_w else None, rho, b, lam,
                       bounds=bounds, form="weighted", p_w=dict(zip(names, p_w)) if p_w else None, decay=mu,
                       r_own=a)


def build_lambda_weighted(names, mu, rho, a, b) -> list[list[Fraction]]:
    """Λ'_ii = -mu_i/2 + rho_i + sum_j a_ij, Λ'_ij = b_ij (exact)."""
    idx = {n: k for k, n in enumerate(names)}
    lam = [[Fraction(0)] * len(names) for _ in names]
    for i in names:
        lam[idx[i]][idx[i]] = -mu[i] / 2 + rho[i] + sum((r for (t, _s), r in a.items() if t == i), Fraction(0))
    for (i, j), r in b.items():
        lam[idx[i]][idx[j]] += r
    return lam
