"""`cvnlc simulate OUT`: integrate the whole network from random points of the certified set (all
must converge) and from points of the boxes outside it (how conservative the certificate is).

Everything is rebuilt from certificate.json alone (the model and the candidates are in it).
Integration: batched classical RK4 in numpy; a trajectory converges if its state norm falls
below ``tol`` by time T, diverges if it leaves a large ball.
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import sympy as sp

from cvnl_lang.compiler.ir import SystemIR
from cvnl_lang.compiler.symbolic import state_symbol, to_sympy
from cvnl_lang.grid import mlp_value_grad


def network_field(ir: SystemIR):
    syms = [state_symbol(s.name, st.name) for s in ir.subsystems for st in s.states]
    rhs = []
    for s in ir.subsystems:
        for st in s.states:
            e = to_sympy(s.equations[st.name])
            for c in ir.couplings:
                if c.target == s.name and c.state == st.name:
                    e = e + to_sympy(c.expr)
            rhs.append(e)
    f = sp.lambdify(syms, rhs, modules="numpy")

    def field(X):
        cols = [X[:, k] for k in range(X.shape[1])]
        return np.stack([np.broadcast_to(np.asarray(v, dtype=float), (X.shape[0],)) for v in f(*cols)], axis=1)
    return syms, field


def candidate_value(entry: dict, X: np.ndarray) -> np.ndarray:
    if entry["candidate"] == "quadratic":
        P = np.array([[float(Fraction(v)) for v in row] for row in entry["P"]])
        return np.einsum("ni,ij,nj->n", X, P, X)
    if entry["candidate"] == "neural":
        layers = [(np.array(L["W"], dtype=np.float64), np.array(L["b"], dtype=np.float64))
                  for L in entry["network"]["layers"]]
        return mlp_value_grad(layers, X)[0]
    if entry["candidate"] == "polynomial":
        out = np.zeros(X.shape[0])
        for coef, exps in entry["polynomial"]["terms"]:
            out += float(Fraction(coef)) * np.prod(X ** np.array(exps), axis=1)
        return out
    raise ValueError(entry["candidate"])


OUTSIDE_FACTOR = 2.0


def sample_region(ir, region: dict, n: int, rng, inside: bool = True, max_tries: int = 200):
    """n network states; each subsystem's block drawn uniformly from its certified set (inside) or,
    for outside samples, from {V <= OUTSIDE_FACTOR * level} with at least one block outside its set."""
    blocks = []
    for s in ir.subsystems:
        lo = np.array([float(Fraction(st.lo)) for st in s.states])
        hi = np.array([float(Fraction(st.hi)) for st in s.states])
        level = float(Fraction(region[s.name]["level"]))
        got = np.zeros((0, len(lo)))
        # outside samples come from just beyond the certified set ({V <= OUTSIDE_FACTOR * level}),
        # where convergence says how conservative the certificate is
        limit = level if inside else OUTSIDE_FACTOR * level
        for _ in range(max_tries):
            X = rng.uniform(lo, hi, size=(max(4 * n, 1000), len(lo)))
            X = X[candidate_value(region[s.name], X) <= limit]
            got = np.concatenate([got, X])[:n]
            if got.shape[0] >= n:
                break
        blocks.append(got)
    X = np.concatenate(blocks, axis=1)
    if not inside:  # keep states with at least one block outside its certified set
        out_mask = np.zeros(X.shape[0], dtype=bool)
        k = 0
        for s in ir.subsystems:
            d = len(s.states)
            out_mask |= candidate_value(region[s.name], X[:, k:k + d]) > float(Fraction(region[s.name]["level"]))
            k += d
        X = X[out_mask]
    return X


def integrate(field, X0, T=40.0, dt=0.01, tol=1e-2, blowup=1e3):
    X = X0.copy()
    alive = np.ones(X.shape[0], dtype=bool)
    for _ in range(int(T / dt)):
        Y = X[alive]
        k1 = field(Y)
        k2 = field(Y + 0.5 * dt * k1)
        k3 = field(Y + 0.5 * dt * k2)
        k4 = field(Y + dt * k3)
        X[alive] = Y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        big = ~np.isfinite(X).all(axis=1) | (np.abs(X).max(axis=1) > blowup)
        alive &= ~big
    norms = np.linalg.norm(np.nan_to_num(X, nan=np.inf), axis=1)
    return norms < tol, norms


def simulate_certificate(cert: dict, n_inside: int = 1000, n_outside: int = 1000, seed: int = 0, T: float = 40.0):
    ir = SystemIR.from_json(cert["model"])
    _syms, field = network_field(ir)
    rng = np.random.default_rng(seed)
    Xin = sample_region(ir, cert["region"], n_inside, rng, inside=True)
    conv_in, _ = integrate(field, Xin, T=T)
    Xout = sample_region(ir, cert["region"], n_outside, rng, inside=False)
    conv_out, _ = integrate(field, Xout, T=T) if Xout.shape[0] else (np.zeros(0, bool), None)
    return {"inside": int(Xin.shape[0]), "inside_converged": int(conv_in.sum()),
            "outside": int(Xout.shape[0]), "outside_converged": int(conv_out.sum()), "T": T, "seed": seed}
