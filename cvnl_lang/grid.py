"""Expressions evaluated on grids of points: the plain-float side of the project, never a proof.

One compiled form serves every grid measurement: the estimates that steer level searches
(verify/verifiers/numeric.py, verify/steps/estimate.py) and the report's measures and plots
(report/area.py, report/measure.py, report/set_plots.py).

Expressions are our own sympy objects (never user text). Each is lambdified once, after every
neural application ``V_S(x)`` and every ``Derivative(V_S(x), x_k)`` in it has been replaced by a
plain symbol; at evaluation time each network is run once per call (forward pass, plus the exact
chain-rule gradient where an expression uses it) and its values feed every expression.

    comp = CompiledExpressions(symbols, [V, lie], functions)
    V_at, lie_at = comp.evaluate(X)                        # X: (points, len(symbols))
    V_all, = compile_candidate(cand).evaluate_batched(n, lambda flat: mesh_points(axes, flat))
"""
from __future__ import annotations

from typing import Callable, Mapping, Sequence

import numpy as np
import sympy as sp
import torch

# points per evaluation call in evaluate_batched: bounds the memory of the points and of the
# networks' hidden activations, whatever the size of the grid
BATCH = 500_000


def mlp_value_grad(layers, X: np.ndarray, activation: str = "tanh", need_grad: bool = True,
                   dtype=torch.float64):
    """V(X) and ∇V(X) (None unless need_grad) for a tanh MLP with a linear 1-output final layer;
    the gradient by one reverse pass (the output is a scalar). Evaluated with torch (float64
    unless asked): its vectorised tanh beats numpy's, and these grids are most of a search's time."""
    if activation != "tanh":
        raise ValueError(f"unsupported activation {activation!r}")

    def t(a):
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64)).to(dtype)

    with torch.no_grad():
        h, acts = t(X), []
        for W, b in layers[:-1]:
            h = torch.tanh(torch.addmm(t(b), h, t(W).T))
            acts.append(h)
        Wf, bf = t(layers[-1][0]), t(layers[-1][1])
        v = (h @ Wf.T + bf)[:, 0].numpy()
        if not need_grad:
            return v, None
        g = Wf[0].expand(X.shape[0], Wf.shape[1])
        for (W, _b), a in zip(reversed(layers[:-1]), reversed(acts)):
            g = (g * (1.0 - a * a)) @ t(W)
        return v, g.numpy()


class CompiledExpressions:
    """Sympy expressions over ``variables`` (which may apply the networks of ``functions``, a
    mapping name -> NeuralFunction, and their first derivatives), compiled once for evaluation
    at many points."""

    def __init__(self, variables: Sequence[sp.Symbol], exprs: Sequence[sp.Expr],
                 functions: Mapping | None = None):
        self.variables = tuple(variables)
        self.exprs = tuple(exprs)
        self.functions = dict(functions or {})
        subs: dict = {}
        self.neural_syms: list[tuple[str, int | None, sp.Symbol]] = []
        for name, fn in self.functions.items():
            app = fn.applied()
            vs = sp.Symbol(f"__{name}_value")
            subs[app] = vs
            self.neural_syms.append((name, None, vs))
            for k, x in enumerate(fn.inputs):
                ds = sp.Symbol(f"__{name}_d{k}")
                subs[sp.Derivative(app, x)] = ds
                self.neural_syms.append((name, k, ds))
        # Derivatives must be replaced before the function applications they contain.
        ordered = sorted(subs.items(), key=lambda kv: 0 if isinstance(kv[0], sp.Derivative) else 1)
        plain = []
        for e in self.exprs:
            for old, new in ordered:
                e = e.xreplace({old: new})
            plain.append(e)
        used = set().union(*[e.free_symbols for e in plain]) if plain else set()
        self.needs_grad = {name for name, k, sym in self.neural_syms if k is not None and sym in used}
        self.args = list(self.variables) + [s for _, _, s in self.neural_syms]
        self.funcs = [sp.lambdify(self.args, e, modules="numpy") for e in plain]

    def evaluate(self, X: np.ndarray, mlp_dtype=torch.float64) -> list[np.ndarray]:
        """Every expression at the points X (rows, one column per variable), as float64 arrays;
        networks in ``mlp_dtype`` (float32 for measurements that re-check the points it could
        misplace, see report/area.py, or that only steer a search)."""
        cols = [X[:, k] for k in range(X.shape[1])]
        cache = {}
        var_index = {v: k for k, v in enumerate(self.variables)}
        for name, k, _s in self.neural_syms:
            if name not in cache:
                fn = self.functions[name]
                Xi = X[:, [var_index[x] for x in fn.inputs]]
                cache[name] = mlp_value_grad(fn.layers, Xi, fn.activation, need_grad=name in self.needs_grad,
                                             dtype=mlp_dtype)
            v, g = cache[name]
            # gradient columns the expressions do not use are not computed: pass a placeholder
            cols.append(v if k is None else (g[:, k] if g is not None else np.zeros(X.shape[0])))
        out = []
        for f in self.funcs:
            r = np.asarray(f(*cols), dtype=float)
            out.append(np.broadcast_to(r, (X.shape[0],)))
        return out

    def evaluate_batched(self, count: int, points_of: Callable[[np.ndarray], np.ndarray],
                         batch: int = BATCH, mlp_dtype=torch.float64, dtype=np.float64) -> list[np.ndarray]:
        """Every expression at the points ``points_of(flat)`` for the flat indices 0..count-1,
        ``batch`` indices at a time, so the points never exist all at once; each expression's
        values concatenated in index order, each batch's cast to ``dtype`` as it comes."""
        parts = []
        for i in range(0, count, batch):
            vals = self.evaluate(points_of(np.arange(i, min(i + batch, count))), mlp_dtype)
            parts.append([np.asarray(v, dtype=dtype) for v in vals])
        if not parts:
            return [np.zeros(0, dtype=dtype) for _ in self.funcs]
        return [np.concatenate([p[k] for p in parts]) for k in range(len(self.funcs))]


class CompiledObligation(CompiledExpressions):
    """An obligation's goal, then the expression of each region constraint, in that order."""

    def __init__(self, ob):
        super().__init__(ob.variables, [ob.goal] + [c.expr for c in ob.region], ob.functions)
        self.ob = ob


def compile_candidate(cand) -> CompiledExpressions:
    """A Lyapunov candidate's V alone, in the candidate's state symbols."""
    return CompiledExpressions(tuple(cand.symbols), [cand.V], cand.functions)


def mesh_points(axes: Sequence[np.ndarray], flat: np.ndarray | None = None) -> np.ndarray:
    """Points of the 'ij' mesh of ``axes`` (one row each, one column per axis): all of them in
    flat (C) order, or those at the flat indices ``flat``."""
    if flat is None:
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1).reshape(-1, len(axes))
    idx = np.unravel_index(flat, tuple(len(a) for a in axes))
    return np.stack([a[i] for a, i in zip(axes, idx)], axis=1)
