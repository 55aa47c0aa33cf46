"""Grid estimates of a trained net's quality: NOT certificates.

``grid_level_estimate`` finds the largest level c such that, on a grid of the subsystem's box,
every grid point of {W <= c} outside a small ball around the origin has grad W . f < 0 and no
point of the box boundary lies in {W <= c}; it returns that c and the area of {W <= c} on the grid.
The verifier's certified level can only be smaller (a grid misses what lies between its points),
so this is an upper estimate for comparing trainings, not a result to report as certified.
"""
from __future__ import annotations

import math

import numpy as np

from cvnl_lang.compiler.ir import Bin, Call, Neg, Num, Pow, SubsystemIR, Var

_NP = {"sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log, "sqrt": np.sqrt,
       "tanh": np.tanh, "abs": np.abs}


def eval_ir(e, values: dict[str, np.ndarray]):
    """Evaluate an IR expression tree with numpy (float64), states looked up by name."""
    if isinstance(e, Num):
        return float(e.value)
    if isinstance(e, Var):
        return values[e.state]
    if isinstance(e, Neg):
        return -eval_ir(e.arg, values)
    if isinstance(e, Bin):
        a, b = eval_ir(e.left, values), eval_ir(e.right, values)
        return {"+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide}[e.op](a, b)
    if isinstance(e, Pow):
        return np.power(eval_ir(e.base, values), eval_ir(e.exponent, values))
    if isinstance(e, Call):
        return _NP[e.fn](eval_ir(e.args[0], values))
    raise TypeError(e)


def net_value_and_lie(layers, x: np.ndarray, fx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h, t = x, fx
    for w, b in layers[:-1]:
        h = np.tanh(h @ w.T + b)
        t = (1 - h * h) * (t @ w.T)
    w, b = layers[-1]
    return (h @ w.T + b)[:, 0], (t @ w.T)[:, 0]


def grid_level_estimate(layers, sub: SubsystemIR, points: tuple[int, ...] | None = None,
                        origin_radius: float = 0.05, inner_quadratic: tuple | None = None) -> dict:
    """{"level", "area", "box_area", "grid"} for one subsystem (2-D or higher: area = volume).

    ``inner_quadratic=(P, c)`` also leaves out {x'Px <= c}, as the verifier does when a quadratic
    certificate covers the inside of the band (only the band {c_in <= W <= c} must decrease).
    """
    lo = [float(Num(s.lo).value) for s in sub.states]
    hi = [float(Num(s.hi).value) for s in sub.states]
    if points is None:
        points = tuple(501 if k == 0 else 1101 for k in range(sub.dim)) if sub.dim == 2 else (41,) * sub.dim
    axes = [np.linspace(a, b, n) for a, b, n in zip(lo, hi, points)]
    mesh = np.meshgrid(*axes, indexing="ij")
    x = np.stack([m.reshape(-1) for m in mesh], axis=1)
    values = {s: x[:, i] for i, s in enumerate(sub.state_names)}
    fx = np.stack([np.broadcast_to(eval_ir(sub.equations[s], values), (x.shape[0],)) for s in sub.state_names], axis=1)
    w, lie = net_value_and_lie(layers, x, fx)
    on_edge = np.zeros(x.shape[0], dtype=bool)
    for i in range(sub.dim):
        on_edge |= (x[:, i] == lo[i]) | (x[:, i] == hi[i])
    near_origin = np.linalg.norm(x, axis=1) <= origin_radius
    if inner_quadratic is not None:
        p, c = np.asarray(inner_quadratic[0], dtype=float), float(inner_quadratic[1])
        near_origin |= np.einsum("ni,ij,nj->n", x, p, x) <= c
    bad = (~near_origin & (lie >= 0)) | on_edge
    level = float(np.min(w[bad])) if bad.any() else float(np.max(w))
    inside = w < level
    cell = math.prod((b - a) / (n - 1) for a, b, n in zip(lo, hi, points))
    return {"level": level, "area": float(inside.sum() * cell), "box_area": math.prod(b - a for a, b in zip(lo, hi)),
            "grid": list(points)}
