"""A fast *estimating* stand-in for the verifier, used only to steer level searches.

It answers ``sup`` by evaluating the goal on a dense grid of the region. Its answers are never
certified and never enter a certificate: the pipeline searches levels with it, then re-runs the
chosen chain through the sound built-in verifier, which alone decides what is certified.

Neural functions are evaluated with numpy (forward pass plus the exact chain-rule gradient);
the rest of an expression goes through ``sympy.lambdify`` of our own sympy objects (never user
text): each ``V_S(x)`` and ``Derivative(V_S(x), x_k)`` is first replaced by a plain symbol.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import sympy as sp
import torch

from cvnl_lang.compiler.obligation import Obligation

GRID_POINTS = 160_000


@dataclass
class NumericSup:
    upper: float | None
    lower: float | None
    empty: bool = False
    leaves: int = 0
    certificate: None = None
    meta: dict = field(default_factory=dict)


def mlp_value_grad(layers, X: np.ndarray, activation: str = "tanh", need_grad: bool = True,
                   dtype=torch.float64):
    """V(X) and ∇V(X) (None unless need_grad) for a tanh MLP with a linear 1-output final layer;
    the gradient by one reverse pass (the output is a scalar). Evaluated with torch (float64
    unless asked): its vectorised tanh is ~3x numpy's here, and these grids are most of a search's time."""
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


class _Compiled:
    def __init__(self, ob: Obligation):
        self.ob = ob
        subs: dict = {}
        self.neural_syms: list[tuple[str, int | None, sp.Symbol]] = []
        exprs = [ob.goal] + [c.expr for c in ob.region]
        for name, fn in ob.functions.items():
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
        for e in exprs:
            for old, new in ordered:
                e = e.xreplace({old: new})
            plain.append(e)
        used = set().union(*[e.free_symbols for e in plain]) if plain else set()
        self.needs_grad = {name for name, k, sym in self.neural_syms if k is not None and sym in used}
        self.args = list(ob.variables) + [s for _, _, s in self.neural_syms]
        self.funcs = [sp.lambdify(self.args, e, modules="numpy") for e in plain]

    def evaluate(self, X: np.ndarray, mlp_dtype=torch.float64) -> list[np.ndarray]:
        """Every expression at the points X; networks in ``mlp_dtype`` (float32 for measurements
        that re-check the points it could misplace, see report/area.py)."""
        cols = [X[:, k] for k in range(X.shape[1])]
        cache = {}
        var_index = {v: k for k, v in enumerate(self.ob.variables)}
        for name, k, _s in self.neural_syms:
            if name not in cache:
                fn = self.ob.functions[name]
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


class NumericVerifier:
    """Grid estimates of sups; ``prove`` is deliberately absent (it cannot prove anything)."""

    name = "numeric-estimate"

    def __init__(self, points: int = GRID_POINTS):
        self.points = points
        self._compiled: dict[tuple, _Compiled] = {}

    def _compiled_for(self, ob: Obligation) -> _Compiled:
        # searches ask the same expressions at many levels: compile (lambdify) each once. The
        # key holds the expressions themselves and the function objects' identities; the cached
        # value keeps those objects alive, so an identity cannot be reused while it is cached.
        key = (tuple(ob.variables), ob.goal, tuple(c.expr for c in ob.region),
               tuple(sorted((name, id(fn)) for name, fn in ob.functions.items())))
        comp = self._compiled.get(key)
        if comp is None:
            if len(self._compiled) >= 4096:
                self._compiled.clear()
            comp = self._compiled[key] = _Compiled(ob)
        return comp

    def _grid(self, ob: Obligation) -> np.ndarray:
        n = len(ob.variables)
        widths = [float(ob.box[v][1] - ob.box[v][0]) for v in ob.variables]
        free = [k for k, w in enumerate(widths) if w > 0]
        per = max(2, int(round(self.points ** (1.0 / max(1, len(free))))))
        axes = []
        for k, v in enumerate(ob.variables):
            lo, hi = float(ob.box[v][0]), float(ob.box[v][1])
            axes.append(np.linspace(lo, hi, per) if k in free else np.array([lo]))
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1).reshape(-1, n)

    def sup(self, ob: Obligation, tol: float = 0.0) -> NumericSup:
        comp = self._compiled_for(ob)
        X = self._grid(ob)
        vals = comp.evaluate(X)
        goal, cons = vals[0], vals[1:]
        mask = np.ones(X.shape[0], dtype=bool)
        for c, arr in zip(ob.region, cons):
            if c.lo is not None:
                mask &= arr >= float(c.lo)
            if c.hi is not None:
                mask &= arr <= float(c.hi)
        if not mask.any():
            return NumericSup(None, None, empty=True)
        m = float(np.max(goal[mask]))
        return NumericSup(m, m)
