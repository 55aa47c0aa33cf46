"""A certified CCT bound from a validated enclosure of the fault-on trajectory.

The fault starts at the operating point (the origin, exactly). A float RK4 simulation of the
fault-on system proposes points p_k at times k h; ``verify/arb/enclosure.py`` turns them into
boxes that provably hold the true trajectory on each step and tests each box against the
certified set R = {x in D : V(x) <= c}. A fault cleared at any time before the first step whose box
fails leaves the state in R, which the post-fault system carries to the origin: that time is a
certified lower bound of the critical clearing time. The float simulation is only a proposal; the
certificate keeps its points, h and the norm so that ``cvnlc recheck`` validates the same boxes.

The norm is the post-fault linearisation's Lyapunov norm (A^T P + P A = -I, ||e||² = e^T P e): the
error of a lightly damped oscillation grows slowly in it, where it would grow with the frequency in
a box norm. Any invertible T is sound; this one keeps the boxes thin.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import sympy as sp

from cvnl_lang.verify.arb.enclosure import enclose, region_test

STEP = Fraction(1, 4000)     # s: the proposal's step (the boxes' error grows with it; 1/1000 lost 2-10% on case9)
HORIZON = Fraction(5)        # s: a trajectory still in R after this long is bounded by it (a 5 s fault)


@dataclass
class EnclosureBound:
    ok: bool
    t_bound: Fraction | None = None
    h: Fraction = STEP
    T: list = field(default_factory=list)          # rows of the norm's matrix (floats)
    points: np.ndarray | None = None               # the proposal p_0 .. p_N (rows)
    stop: str = ""
    error_max: float = 0.0
    failure: str | None = None
    wall_s: float = 0.0


def fault_on_field(network, fault_ir) -> tuple[list, list]:
    """(states, F): the network's states in order and the fault-on vector field in them."""
    from .fault import fault_field
    st = network.structure
    fields, couplings = fault_field(fault_ir)
    states, F = [], []
    for n, node in st.nodes.items():
        total = sp.Matrix(fields[n])
        for (t, s), G in couplings.items():
            if t == n:
                total += G
        states += list(node.symbols)
        F += [sp.expand(e) for e in total]
    return states, F


def network_V(network) -> sp.Expr:
    att, st = network.attempt, network.structure
    return sp.Add(*[att.faces[n] for n in st.nodes], *[e.storage for e in st.edges])


def lyapunov_norm(post_field: list, states: list) -> list:
    """T with T^T T = P, A^T P + P A = -I for the post-fault linearisation A (floats)."""
    import scipy.linalg as sl
    A = np.array(sp.Matrix(post_field).jacobian(states).subs({x: 0 for x in states}).tolist(), dtype=float)
    P = sl.solve_continuous_lyapunov(A.T, -np.eye(len(states)))
    P = (P + P.T) / 2
    try:
        return np.linalg.cholesky(P).T.tolist()
    except np.linalg.LinAlgError:   # not definite (should not happen for a certified network): unit norm
        return np.eye(len(states)).tolist()


def propose(F: list, states: list, V: sp.Expr, level: Fraction, box: dict, h: Fraction = STEP,
            horizon: Fraction = HORIZON) -> np.ndarray:
    """RK4 points from the origin until V passes the level or the state leaves D (one step
    beyond), or the horizon."""
    f = sp.lambdify(states, F, modules="numpy")
    Vf = sp.lambdify(states, V, modules="numpy")
    lo = np.array([float(box[x][0]) for x in states])
    hi = np.array([float(box[x][1]) for x in states])
    dt = float(h)

    def rhs(x):
        return np.array(f(*x), dtype=float)
    x = np.zeros(len(states))
    points = [x.copy()]
    for _ in range(int(horizon / h)):
        k1 = rhs(x)
        k2 = rhs(x + dt / 2 * k1)
        k3 = rhs(x + dt / 2 * k2)
        k4 = rhs(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        points.append(x.copy())
        if not np.all(np.isfinite(x)) or float(Vf(*x)) > float(level) or np.any(x < lo) or np.any(x > hi):
            break
    return np.array(points)


def enclosure_bound(ctx, network, fault_ir, post_field: list) -> EnclosureBound:
    t0 = time.perf_counter()
    states, F = fault_on_field(network, fault_ir)
    V = network_V(network)
    level = Fraction(network.level)
    box = {x: r for per in network.attempt.boxes.values() for x, r in per.items()}
    res = EnclosureBound(False)
    res.T = lyapunov_norm(post_field, states)
    res.points = propose(F, states, V, level, box)
    jac = sp.Matrix(F).jacobian(states)
    try:
        enc = enclose(states, F, jac, res.T, res.h, res.points, region_test(states, V, level, box))
    except (ValueError, ZeroDivisionError) as e:
        res.failure = f"the enclosure could not be computed: {e}"
        res.wall_s = time.perf_counter() - t0
        return res
    res.ok = True
    res.t_bound = enc.steps_passed * res.h
    res.points = res.points[:enc.steps_passed + 2]     # what the re-check walks (one step beyond the last box)
    res.stop = enc.stop
    res.error_max = max(enc.errors) if enc.errors else 0.0
    res.wall_s = time.perf_counter() - t0
    return res
