"""Squared Frobenius norms in the P-weighted coordinates y_i = P_i^(1/2) x_i, as exact rational expressions.

||P_i^(1/2) M P_j^(-1/2)||_F^2 = tr(M' P_i M P_j^-1) (cyclic trace), so no square root of a matrix is
ever formed. The spectral norm is at most the Frobenius norm, and the two agree when M has rank one
(a coupling that enters a single state, the usual case). Used by the weighted form of Step 1.
"""
from __future__ import annotations

import sympy as sp


def weighted_frobenius_sq(M: sp.Matrix, P_out: sp.Matrix, P_in_inv: sp.Matrix) -> sp.Expr:
    """||P_out^(1/2) M P_in^(-1/2)||_F^2 = tr(M' P_out M P_in^-1), expanded."""
    return sp.expand((M.T * P_out * M * P_in_inv).trace())


def remainder_goal(sd) -> sp.Expr:
    """rho_i^2 integrand: ||P_i^(1/2) Dg_i P_i^(-1/2)||_F^2 (g_i = f_i - A_i x_i)."""
    return weighted_frobenius_sq(sd.Dg, sd.P, sd.P.inv())


def own_linear_part(cd, n_target: int) -> sp.Matrix:
    """C_ij = D_{x_i}G_ij(0, 0): the coupling's linear action on its target's own states. Step 1
    keeps it in the target's linear dynamics (A_i + sum_j C_ij) with its sign: a diffusive or
    power-flow coupling damps its target, which a norm bound would count against it."""
    at_zero = {v: 0 for v in cd.variables}
    return cd.DG[:, :n_target].subs(at_zero)


def coupling_goals(sd_target, sd_source, cd) -> tuple[sp.Expr, sp.Expr]:
    """(a_ij^2, b_ij^2) integrands: ||P_i^(1/2) (D_{x_i}G_ij - C_ij) P_i^(-1/2)||_F^2 and
    ||P_i^(1/2) D_{x_j}G_ij P_j^(-1/2)||_F^2, from DG = [D_{x_i}G | D_{x_j}G]."""
    n = len(sd_target.symbols)
    own, other = cd.DG[:, :n] - own_linear_part(cd, n), cd.DG[:, n:]
    return (weighted_frobenius_sq(own, sd_target.P, sd_target.P.inv()),
            weighted_frobenius_sq(other, sd_target.P, sd_source.P.inv()))
