"""Obligation: the contract between the compiler and every verifier (built-in, dReal, z3, cvc5).

An obligation reads "for all ``variables`` in ``box`` that satisfy every ``region`` constraint,
``goal <= bound``". Back ends emit its negation (``unsat`` = proved).

A *query* obligation (``bound is None``) asks instead for certified bounds of ``sup goal`` over the
region; the built-in verifier answers it directly (best-first branch and bound), and the bound it
returns is then fixed into a plain obligation (``with_bound``) for the certificate and SMT files.

Expressions are sympy expressions over real state symbols (``cvnl_lang.compiler.symbolic``) with
exact Rational constants. A neural candidate appears as an undefined sympy function applied to
its subsystem's state symbols, ``V_S3(S3.x1, S3.x2)``; its gradient as sympy ``Derivative``
objects of that application. ``functions`` binds each such name to its weights, so every
verifier sees one expression and decides how to evaluate it (the SMT printer expands neurons
into ``define-fun`` macros; the built-in verifier evaluates the MLP and its gradient on boxes).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from fractions import Fraction
from typing import Any

import numpy as np
import sympy as sp

from cvnl_lang.diagnostics import Span

KINDS = ("local", "local_gain", "quad_roa", "neural_roa", "poly_roa", "neural_incl", "box", "nonempty",
         "gain", "reach", "reach_direct")


@dataclass(frozen=True)
class Constraint:
    """lo <= expr <= hi; either side may be None (unbounded)."""

    expr: sp.Expr
    lo: Fraction | None = None
    hi: Fraction | None = None


@dataclass(frozen=True, eq=False)
class NeuralFunction:
    """A tanh (or other) MLP V(x) = final(act(... act(W0 x + b0) ...)); exact float64 weights.

    layers: hidden layers [(W, b), ...] then the final linear layer (1 output). ``inputs`` are the
    state symbols in argument order.
    """

    name: str
    inputs: tuple[sp.Symbol, ...]
    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    activation: str = "tanh"

    def applied(self) -> sp.Expr:
        return sp.Function(self.name)(*self.inputs)

    def gradient(self) -> list[sp.Expr]:
        v = self.applied()
        return [sp.Derivative(v, x) for x in self.inputs]

    def digest(self) -> str:
        """A hex digest of the network's contents (activation, layer shapes, exact weights), not
        its name: equal networks under other names share it (caches and twins key on it)."""
        h = hashlib.sha256(str(self.activation).encode())
        for W, b in self.layers:
            h.update(repr((np.shape(W), np.shape(b))).encode())
            h.update(np.ascontiguousarray(W, dtype="<f8").tobytes())
            h.update(np.ascontiguousarray(b, dtype="<f8").tobytes())
        return h.hexdigest()

    def to_json(self) -> dict:
        return {"activation": self.activation,
                "layers": [{"W": W.tolist(), "b": b.tolist()} for W, b in self.layers]}


@dataclass(frozen=True)
class Obligation:
    id: str                              # stable, readable, file-name safe: "gain.S3.S9", "local.S1"
    kind: str                            # one of KINDS
    variables: tuple[sp.Symbol, ...]     # ordered; every one bounded by ``box``
    box: dict[sp.Symbol, tuple[Fraction, Fraction]]
    region: tuple[Constraint, ...]
    goal: sp.Expr
    bound: Fraction | None               # None: an optimisation query (sup goal over region)
    origin: Span | None = None
    functions: dict[str, NeuralFunction] = field(default_factory=dict)
    needs: frozenset[str] = frozenset()  # function symbols used: {"tanh", "sin", ...}
    meta: dict[str, Any] = field(default_factory=dict)  # subsystem names, levels, epsilon, delta ...

    @property
    def is_query(self) -> bool:
        return self.bound is None

    def with_bound(self, bound: Fraction) -> "Obligation":
        return replace(self, bound=Fraction(bound))


@dataclass
class ObligationSet:
    items: list[Obligation] = field(default_factory=list)

    def add(self, ob: Obligation) -> None:
        if any(o.id == ob.id for o in self.items):
            raise ValueError(f"duplicate obligation id {ob.id}")
        self.items.append(ob)

    def by_kind(self, kind: str) -> list[Obligation]:
        return [o for o in self.items if o.kind == kind]

    def __iter__(self):
        return iter(self.items)

    def __len__(self) -> int:
        return len(self.items)
