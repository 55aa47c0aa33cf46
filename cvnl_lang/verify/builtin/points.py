"""Plain float64 values of a program at points: a cheap *screen*, never a bound.

The searches try many candidate points (box centres, vertices) as witnesses of a large goal
value. Evaluating all of them with outward-rounded intervals cost about a third of a sup query;
this module evaluates them in plain float64 (about a third of the cost) so that only the few best
are then evaluated rigorously (``Evaluator.point_values``), which alone decides what is used.
"""
from __future__ import annotations

import torch

from cvnl_lang import functions

_UNARY = {"neg": torch.neg, "inv": torch.reciprocal, **{f.name: getattr(torch, f.torch) for f in functions.TABLE}}


def _mlp(layers, x: torch.Tensor, need_grad: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Value [B] and gradient [B, n] (None unless ``need_grad``) of a tanh MLP with a linear
    one-output final layer."""
    acts = []
    h = x
    for W, b in layers[:-1]:
        h = torch.tanh(torch.addmm(b, h, W.T))
        acts.append(h)
    WL, bL = layers[-1]
    v = (h @ WL.T + bL)[:, 0]
    if not need_grad:
        return v, None
    g = WL[0].expand(x.shape[0], WL.shape[1])
    for (W, _b), a in zip(reversed(layers[:-1]), reversed(acts)):
        g = (g * (1.0 - a * a)) @ W
    return v, g


def point_estimates(prog, weights, pts: torch.Tensor) -> list[torch.Tensor]:
    """Approximate value of every output of ``prog`` at the points [B, n] (NaN where undefined)."""
    vals: list = []
    mlps: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
    for i, nd in enumerate(prog.nodes):
        op = nd.op
        if op == "var":
            v = pts[:, nd.data]
        elif op == "const":
            v = torch.full((pts.shape[0],), 0.5 * nd.data[0] + 0.5 * nd.data[1], dtype=pts.dtype)
        elif op == "add":
            v = vals[nd.args[0]] + vals[nd.args[1]]
        elif op == "mul":
            v = vals[nd.args[0]] * vals[nd.args[1]]
        elif op == "powi":
            v = vals[nd.args[0]] ** nd.data
        elif op in _UNARY:
            v = _UNARY[op](vals[nd.args[0]])
        elif op == "mlp":
            mlps[i] = _mlp(weights[i], torch.stack([vals[j] for j in nd.args], 1), prog.grad_used(i))
            v = None
        elif op == "mlp_out":
            value, grad = mlps[nd.args[0]]
            v = value if nd.data == 0 else grad[:, nd.data - 1]
        elif op == "mlp_dir":
            _value, grad = mlps[nd.args[0]]
            v = (grad * torch.stack([vals[j] for j in nd.args[1:]], 1)).sum(1)
        else:
            raise ValueError(f"unknown op {op}")
        vals.append(v)
    return [vals[k] for k in prog.outputs]
