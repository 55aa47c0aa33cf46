"""The network certificate's set R = {x in D : V(x) <= c} for people: per-subsystem slices (the
section through the origin of every other subsystem), their areas and shares of the domain, and
draws from R. Estimates on grids and by rejection sampling; the certificate itself is R.

Read from certificate.json's ``network_certificate`` (``outputs/network_json.py``), so the report,
the plots and ``cvnlc simulate`` see the same set the checker re-derives.
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import sympy as sp

SLICE_GRID = 201      # points per axis of a slice's grid (2-D subsystems); fewer in more dimensions


class NetworkSet:
    def __init__(self, data: dict, model_states: dict):
        """``data``: certificate.json's network_certificate; ``model_states``: {subsystem: [state names]}
        in the model's order."""
        from cvnl_lang.verify.arb.serialize import expr_from_json
        self.level = float(Fraction(data["level"]))
        self.names = list(model_states)
        self.states = model_states
        self.symbols = {n: [sp.Symbol(f"{n}.{s}", real=True) for s in model_states[n]] for n in self.names}
        self.box = {n: np.array([[float(Fraction(x)) for x in data["boxes"][n][s]] for s in model_states[n]])
                    for n in self.names}
        self.node = {n: self._fn(expr_from_json(data["storages"][n]), self.symbols[n]) for n in self.names}
        self.edges = []
        for e in data["edges"]:
            syms = self.symbols[e["a"]] + self.symbols[e["b"]]
            self.edges.append((e["a"], e["b"], self._fn(expr_from_json(e["storage"]), syms)))

    @staticmethod
    def _fn(expr, symbols):
        f = sp.lambdify(symbols, expr, modules="numpy")
        return lambda X: np.broadcast_to(np.asarray(f(*[X[:, k] for k in range(X.shape[1])]), dtype=float),
                                         (X.shape[0],))

    def offsets(self) -> dict[str, tuple[int, int]]:
        out, k = {}, 0
        for n in self.names:
            out[n] = (k, k + len(self.states[n]))
            k += len(self.states[n])
        return out

    def value(self, X: np.ndarray) -> np.ndarray:
        """V at the rows of X (the subsystems' states side by side, in model order)."""
        off = self.offsets()
        total = sum(self.node[n](X[:, a:b]) for n, (a, b) in off.items())
        for a, b, fn in self.edges:
            (a0, a1), (b0, b1) = off[a], off[b]
            total = total + fn(np.concatenate([X[:, a0:a1], X[:, b0:b1]], axis=1))
        return total

    def inside_box(self, X: np.ndarray) -> np.ndarray:
        off, ok = self.offsets(), np.ones(X.shape[0], dtype=bool)
        for n, (a, b) in off.items():
            ok &= np.all((X[:, a:b] >= self.box[n][:, 0]) & (X[:, a:b] <= self.box[n][:, 1]), axis=1)
        return ok

    def contains(self, X: np.ndarray) -> np.ndarray:
        return self.inside_box(X) & (self.value(X) <= self.level)

    def slice_grid(self, n: str):
        """(grid points of D_n, mask of the slice {x_n : V(x_n, 0) <= c}, cell measure)."""
        d = len(self.states[n])
        per = max(5, int(round((SLICE_GRID ** 2) ** (1.0 / d))))
        axes = [np.linspace(lo, hi, per) for lo, hi in self.box[n]]
        mesh = np.meshgrid(*axes, indexing="ij")
        P = np.stack([m.ravel() for m in mesh], axis=1)
        off = self.offsets()
        X = np.zeros((P.shape[0], sum(len(s) for s in self.states.values())))
        X[:, off[n][0]:off[n][1]] = P
        cell = float(np.prod([(hi - lo) / (per - 1) for lo, hi in self.box[n]]))
        return P, self.value(X) <= self.level, cell

    def slice_measure(self, n: str) -> float:
        P, mask, cell = self.slice_grid(n)
        return float(mask.sum()) * cell

    def sample(self, count: int, rng, inside: bool = True, max_tries: int = 400, outside_factor: float = 1.2):
        """Draws from R (inside) or from {c < V <= factor c} in the box (outside), by rejection from
        the box and from shrunken boxes (R is thin in many dimensions). Raises ValueError if too few."""
        off = self.offsets()
        dim = sum(len(s) for s in self.states.values())
        got = []
        scale = 1.0
        for _ in range(max_tries):
            X = np.empty((4096, dim))
            for n, (a, b) in off.items():
                lo, hi = self.box[n][:, 0] * scale, self.box[n][:, 1] * scale
                X[:, a:b] = lo + (hi - lo) * rng.random((4096, b - a))
            v = self.value(X)
            mask = (v <= self.level) if inside else (v > self.level) & (v <= outside_factor * self.level)
            mask &= self.inside_box(X)
            got.append(X[mask])
            if sum(len(g) for g in got) >= count:
                return np.concatenate(got)[:count]
            if not mask.any():
                scale *= 0.8 if inside else 1.0
        raise ValueError(f"only {sum(len(g) for g in got)} of {count} draws found in the network set")


def network_set(cert: dict) -> NetworkSet:
    model = cert["model"]
    states = {s["name"]: [st["name"] for st in s["states"]] for s in model["subsystems"]}
    return NetworkSet(cert["network_certificate"], states)
