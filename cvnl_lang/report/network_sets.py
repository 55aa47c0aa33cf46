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
        self.data = data
        self.level = float(Fraction(data["level"]))
        self.names = list(model_states)
        self.states = model_states
        self.symbols = {n: [sp.Symbol(f"{n}.{s}", real=True) for s in model_states[n]] for n in self.names}
        self.box = {n: np.array([[float(Fraction(x)) for x in data["boxes"][n][s]] for s in model_states[n]])
                    for n in self.names}
        # each storage may use its own subsystem's (an edge's: its two subsystems') states only
        self.node_exprs = {n: expr_from_json(data["storages"][n], [str(v) for v in self.symbols[n]])
                           for n in self.names}
        self.node = {n: self._fn(self.node_exprs[n], self.symbols[n]) for n in self.names}
        self.edges, self.edge_exprs = [], []
        for e in data["edges"]:
            syms = self.symbols[e["a"]] + self.symbols[e["b"]]
            expr = expr_from_json(e["storage"], [str(v) for v in syms])
            self.edge_exprs.append((e["a"], e["b"], expr))
            self.edges.append((e["a"], e["b"], self._fn(expr, syms)))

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
        # cell midpoints: each point stands for its own cell, so the whole box measures exactly its volume
        axes = [lo + (hi - lo) * (np.arange(per) + 0.5) / per for lo, hi in self.box[n]]
        mesh = np.meshgrid(*axes, indexing="ij")
        P = np.stack([m.ravel() for m in mesh], axis=1)
        cell = float(np.prod([(hi - lo) / per for lo, hi in self.box[n]]))
        return P, self.slice_values(n, P) <= self.level, cell

    def slice_measure(self, n: str) -> float:
        P, mask, cell = self.slice_grid(n)
        return float(mask.sum()) * cell

    def draws(self, count: int, rng, inside: bool = True, max_tries: int = 400,
              outside_factor: float = 1.2) -> np.ndarray:
        """Up to ``count`` draws from R (inside) or from {x in D : c < V(x) <= factor c} (outside), by
        rejection from the box and, for R, from shrunken boxes once a batch finds none (R is thin in
        many dimensions, so the draws are not uniform on R). Fewer when the tries run out."""
        off = self.offsets()
        dim = sum(len(s) for s in self.states.values())
        got, found = [], 0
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
            found += int(mask.sum())
            if found >= count:
                break
            if not mask.any():
                scale *= 0.8 if inside else 1.0
        return np.concatenate(got)[:count] if got else np.zeros((0, dim))

    def sample(self, count: int, rng, inside: bool = True, max_tries: int = 400, outside_factor: float = 1.2):
        """``count`` draws (``draws``); ValueError if fewer were found."""
        X = self.draws(count, rng, inside, max_tries, outside_factor)
        if X.shape[0] < count:
            raise ValueError(f"only {X.shape[0]} of {count} draws found in the network set")
        return X

    def project(self, X: np.ndarray, n: str) -> np.ndarray:
        """Subsystem n's block of the rows of X."""
        a, b = self.offsets()[n]
        return X[:, a:b]

    def slice_values(self, n: str, P: np.ndarray) -> np.ndarray:
        """V(x_n, 0) at the rows of P (states of subsystem n; every other subsystem at its origin)."""
        off = self.offsets()
        X = np.zeros((P.shape[0], sum(len(s) for s in self.states.values())))
        X[:, off[n][0]:off[n][1]] = P
        return self.value(X)

def short_formula(expr, limit: int = 110) -> str:
    """A storage for people: exact when short, else with 4 significant digits, cut at ``limit``."""
    text = sp.sstr(expr)
    if len(text) > limit:
        text = sp.sstr(sp.N(expr, 4))
    return text if len(text) <= limit else text[:limit - 1] + "…"


def network_figures(ns: NetworkSet) -> dict:
    """What the report states about the network form: the level, ε, the box, what was proved, the
    storages and each subsystem's slice {x_i : V(x_i, 0) <= c} (a grid estimate of its measure)."""
    data = ns.data
    pieces = data.get("pieces", [])
    slices = {}
    for n in ns.names:
        measure = ns.slice_measure(n)
        box = float(np.prod(ns.box[n][:, 1] - ns.box[n][:, 0]))
        slices[n] = {"dimension": len(ns.states[n]), "measure": measure, "box_measure": box,
                     "share": measure / box if box > 0 else None}
    return {"form": "network", "claim": data.get("claim"),
            "level": ns.level, "level_exact": str(data["level"]),
            "epsilon_cross": float(Fraction(data["epsilon_cross"])), "epsilon_cross_exact": str(data["epsilon_cross"]),
            "box_scale": str(data.get("box_scale")),
            "boxes": {n: {s: [float(lo), float(hi)] for s, (lo, hi) in zip(ns.states[n], ns.box[n])}
                      for n in ns.names},
            "node_storages": len(ns.node), "edge_storages": len(ns.edges),
            "pieces": len(pieces), "pieces_proved": sum(1 for p in pieces if not p.get("zero")),
            "pieces_zero": sum(1 for p in pieces if p.get("zero")),
            "storages": {n: short_formula(e) for n, e in ns.node_exprs.items()},
            "edge_storage_formulas": [{"a": a, "b": b, "storage": short_formula(e)} for a, b, e in ns.edge_exprs],
            "face_minima": {n: float(Fraction(v)) for n, v in data.get("face_minima", {}).items()},
            "level_limit": _level_limit(data.get("face_bounds") or []),
            "slices": slices, "slice_total": sum(s["measure"] for s in slices.values()),
            "slice_method": f"cell midpoints of a grid of D_i ({SLICE_GRID} x {SLICE_GRID} points for a 2-D "
                            "subsystem, about as many in other dimensions)"}


def _level_limit(bounds: list) -> dict | None:
    """The face whose bound sets the level: its own storage's share and each neighbour's."""
    if not bounds:
        return None
    least = min(bounds, key=lambda b: Fraction(b["total"]))
    return {"subsystem": least["subsystem"], "face": least["face"], "total": float(Fraction(least["total"])),
            "own": float(Fraction(least["own"])), "via": {j: float(Fraction(v)) for j, v in least["via"].items()}}


def network_set(cert: dict) -> NetworkSet:
    model = cert["model"]
    states = {s["name"]: [st["name"] for st in s["states"]] for s in model["subsystems"]}
    return NetworkSet(cert["network_certificate"], states)
