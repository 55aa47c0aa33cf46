"""A fast *estimating* stand-in for the verifier, used only to steer level searches.

It answers ``sup`` by evaluating the goal on a dense grid of the region. Its answers are never
certified and never enter a certificate: the pipeline searches levels with it, then re-runs the
chosen chain through the sound built-in verifier, which alone decides what is certified.

The grid evaluation is ``cvnl_lang/grid.py``'s (shared with the report's measures and the chain
estimates): networks in torch float64 (forward pass plus the exact chain-rule gradient), the rest
of an expression through ``sympy.lambdify`` of our own sympy objects (never user text).
"""
from __future__ import annotations

import numpy as np

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.grid import CompiledObligation
from cvnl_lang.verify.contract import SerialVerifier, SupResult

GRID_POINTS = 160_000


class NumericVerifier(SerialVerifier):
    """Grid estimates of sups (``upper`` and ``lower``: the grid maximum, certified as neither);
    ``prove`` raises: an estimate cannot prove anything."""

    name = "numeric-estimate"

    def __init__(self, points: int = GRID_POINTS):
        self.points = points
        self._compiled: dict[tuple, CompiledObligation] = {}

    def _compiled_for(self, ob: Obligation) -> CompiledObligation:
        # searches ask the same expressions at many levels: compile (lambdify) each once. The
        # key holds the expressions themselves and the function objects' identities; the cached
        # value keeps those objects alive, so an identity cannot be reused while it is cached.
        key = (tuple(ob.variables), ob.goal, tuple(c.expr for c in ob.region),
               tuple(sorted((name, id(fn)) for name, fn in ob.functions.items())))
        comp = self._compiled.get(key)
        if comp is None:
            if len(self._compiled) >= 4096:
                self._compiled.clear()
            comp = self._compiled[key] = CompiledObligation(ob)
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

    def prove(self, ob: Obligation, max_boxes=None):
        raise NotImplementedError(f"the numeric estimator cannot prove {ob.id}: it only estimates sups to "
                                  "steer level searches; claims go to a sound verifier (BuiltinVerifier)")

    def sup(self, ob: Obligation, tol: float = 0.0) -> SupResult:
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
            return SupResult(-np.inf, None, empty=True)
        m = float(np.max(goal[mask]))
        return SupResult(m, m)
