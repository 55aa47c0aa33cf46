"""`cvnlc simulate OUT`: integrate the whole network from random points of the certified set (all
must converge) and from points of the boxes outside it (how conservative the certificate is).

Everything is rebuilt from certificate.json alone (the model and the candidates are in it). A
network certificate (``"form": "network"``) certifies one set R = {x in D : V(x) <= c} of the whole
network's space: its starting points are drawn from R and from {x in D : c < V <= 1.2 c}
(report/network_sets.py), not subsystem by subsystem.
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


class EmptyRegion(ValueError):
    """A certified set with no point to start from (a level 0, or none found by sampling)."""


def _box(sub):
    return (np.array([float(Fraction(st.lo)) for st in sub.states]),
            np.array([float(Fraction(st.hi)) for st in sub.states]))


def _quadratic_matrix(entry: dict) -> np.ndarray | None:
    if entry["candidate"] != "quadratic":
        return None
    return np.array([[float(Fraction(v)) for v in row] for row in entry["P"]])


def _ellipsoid_draws(P: np.ndarray, limit: float, count: int, rng) -> np.ndarray:
    """Uniform points of {x : x'Px <= limit}: a uniform point of the unit ball mapped by
    sqrt(limit) L^-T, where P = L L' (so a tiny set is sampled as easily as a large one)."""
    d = P.shape[0]
    L = np.linalg.cholesky(P)
    g = rng.standard_normal((count, d))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    ball = g * rng.random((count, 1)) ** (1.0 / d)
    return np.sqrt(limit) * np.linalg.solve(L.T, ball.T).T


def _ellipsoid_is_smaller(P: np.ndarray, limit: float, lo: np.ndarray, hi: np.ndarray) -> bool:
    from math import gamma, pi
    d = P.shape[0]
    volume = pi ** (d / 2) / gamma(d / 2 + 1) * limit ** (d / 2) / np.sqrt(max(np.linalg.det(P), 1e-300))
    return volume < float(np.prod(hi - lo))


def _draw_block(sub, entry: dict, limit: float, n: int, rng, max_tries: int) -> np.ndarray:
    """Up to n uniform points of {x in box : V(x) <= limit}: drawn from the box and kept where V <=
    limit or, for a quadratic candidate whose ellipsoid is smaller than the box, drawn from the
    ellipsoid and kept where they lie in the box."""
    lo, hi = _box(sub)
    P = _quadratic_matrix(entry)
    from_ellipsoid = P is not None and _ellipsoid_is_smaller(P, limit, lo, hi)
    got = np.zeros((0, len(lo)))
    for _ in range(max_tries):
        count = max(4 * n, 1000)
        if from_ellipsoid:
            X = _ellipsoid_draws(P, limit, count, rng)
            X = X[np.all((X >= lo) & (X <= hi), axis=1)]
        else:
            X = rng.uniform(lo, hi, size=(count, len(lo)))
            X = X[candidate_value(entry, X) <= limit]
        got = np.concatenate([got, X])[:n]
        if got.shape[0] >= n:
            break
    return got


def sample_region(ir, region: dict, n: int, rng, inside: bool = True, max_tries: int = 200):
    """n network states; each subsystem's block drawn uniformly from its certified set (inside) or,
    for outside samples, from {V <= OUTSIDE_FACTOR * level} with at least one block outside its set.
    Fewer than n when sampling finds fewer points of some subsystem's set (every block then keeps as
    many as the scarcest); EmptyRegion when a set has a level 0 or no point was found."""
    blocks = []
    for s in ir.subsystems:
        level = float(Fraction(region[s.name]["level"]))
        if not level > 0:
            raise EmptyRegion(f"the certified set of {s.name} has level {region[s.name]['level']}: a single point, "
                              "no region to sample")
        # outside samples come from just beyond the certified set ({V <= OUTSIDE_FACTOR * level}),
        # where convergence says how conservative the certificate is
        limit = level if inside else OUTSIDE_FACTOR * level
        block = _draw_block(s, region[s.name], limit, n, rng, max_tries)
        if inside and block.shape[0] == 0:
            raise EmptyRegion(f"no point of {s.name}'s box was found in its certified set {{V <= {level:.4g}}} "
                              f"after {max_tries} batches of draws")
        blocks.append(block)
    common = min(b.shape[0] for b in blocks)
    X = np.concatenate([b[:common] for b in blocks], axis=1)
    if not inside:  # keep states with at least one block outside its certified set
        out_mask = np.zeros(X.shape[0], dtype=bool)
        k = 0
        for s in ir.subsystems:
            d = len(s.states)
            out_mask |= candidate_value(region[s.name], X[:, k:k + d]) > float(Fraction(region[s.name]["level"]))
            k += d
        X = X[out_mask]
    return X


SETTLE_EVERY = 25      # RK4 steps between the ``settled`` tests


def integrate(field, X0, T=40.0, dt=0.01, tol=1e-2, blowup=1e3, settled=None):
    """RK4 from the rows of X0: (converged, final norms), converged = |x| < tol at T. ``settled``
    (a test of points): a trajectory it accepts counts as converged from then on (a certified region
    of attraction, say) and is not integrated further; its norm is reported as 0."""
    X = X0.copy()
    alive = np.ones(X.shape[0], dtype=bool)
    done = np.zeros(X.shape[0], dtype=bool)
    for step in range(int(T / dt)):
        if settled is not None and step % SETTLE_EVERY == 0:
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            got = idx[settled(X[idx])]
            done[got] = True
            alive[got] = False
        Y = X[alive]
        k1 = field(Y)
        k2 = field(Y + 0.5 * dt * k1)
        k3 = field(Y + 0.5 * dt * k2)
        k4 = field(Y + dt * k3)
        X[alive] = Y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        big = ~np.isfinite(X).all(axis=1) | (np.abs(X).max(axis=1) > blowup)
        alive &= ~big
    norms = np.where(done, 0.0, np.linalg.norm(np.nan_to_num(X, nan=np.inf), axis=1))
    return done | (norms < tol), norms


# the network form's "just outside": {x in D : c < V(x) <= NETWORK_OUTSIDE_FACTOR c}
NETWORK_OUTSIDE_FACTOR = 1.2


def is_network_form(cert: dict) -> bool:
    return cert.get("form") == "network" and "network_certificate" in cert


def sample_network_set(cert: dict, n: int, rng, inside: bool = True):
    """The network form's starting points: draws from R = {x in D : V(x) <= c} (inside; EmptyRegion
    when none is found) or from {x in D : c < V(x) <= 1.2 c} (outside; fewer when few are found)."""
    from cvnl_lang.report.network_sets import network_set
    ns = network_set(cert)
    if not ns.level > 0:
        raise EmptyRegion(f"the network certificate's level is {ns.data['level']}: no region to sample")
    X = ns.draws(n, rng, inside=inside, outside_factor=NETWORK_OUTSIDE_FACTOR)
    if inside and X.shape[0] == 0:
        raise EmptyRegion("no point of the box D was found in the network set {V <= c}")
    return X


def outside_rule(cert: dict) -> str:
    """Where the 'just outside' starting points come from, in words."""
    if is_network_form(cert):
        return f"c < V <= {NETWORK_OUTSIDE_FACTOR:g} c inside the box D"
    return f"V_i <= {OUTSIDE_FACTOR:g} level_i with at least one subsystem outside its set"


def simulate_certificate(cert: dict, n_inside: int = 1000, n_outside: int = 1000, seed: int = 0, T: float = 40.0):
    ir = SystemIR.from_json(cert["model"])
    _syms, field = network_field(ir)
    rng = np.random.default_rng(seed)
    if is_network_form(cert):   # the certified set is R in the whole network's space, not a product
        Xin = sample_network_set(cert, n_inside, rng, inside=True)
        Xout = sample_network_set(cert, n_outside, rng, inside=False)
    else:
        Xin = sample_region(ir, cert["region"], n_inside, rng, inside=True)
        Xout = sample_region(ir, cert["region"], n_outside, rng, inside=False)
    conv_in, _ = integrate(field, Xin, T=T)
    conv_out, _ = integrate(field, Xout, T=T) if Xout.shape[0] else (np.zeros(0, bool), None)
    out = {"inside": int(Xin.shape[0]), "inside_converged": int(conv_in.sum()),
           "outside": int(Xout.shape[0]), "outside_converged": int(conv_out.sum()), "T": T, "seed": seed,
           "form": "network" if is_network_form(cert) else "product", "outside_rule": outside_rule(cert)}
    if Xin.shape[0] < n_inside:
        out["note"] = (f"only {Xin.shape[0]} of the {n_inside} starting points asked for were found in the "
                       "certified set (a set tiny against its box)")
    return out
