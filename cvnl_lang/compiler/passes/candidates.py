"""Lyapunov candidates of one subsystem as sympy expressions, ready for the obligation builders.

- quadratic: V = x^T P x with the exact P of ``derive``; grad = 2 P x (exact).
- neural: V = V_<S>(x...) an undefined sympy function bound to a :class:`NeuralFunction` (exact float64 weights);
  grad = [Derivative(V_<S>(x...), x_k)]. Back ends expand it (SMT: define-fun macros; built-in: MLP on boxes).
- polynomial: V = sum coef * prod x_k^e_k with exact rational coefficients.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Sequence

import numpy as np
import sympy as sp

from cvnl_lang.compiler.obligation import NeuralFunction

ACTIVATIONS = ("tanh",)


@dataclass(frozen=True, eq=False)
class Candidate:
    subsystem: str
    kind: str                      # "quadratic" | "neural" | "polynomial"
    V: sp.Expr
    grad: list[sp.Expr]            # d V / d x_k, in the subsystem's state order
    functions: dict[str, NeuralFunction] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)
    symbols: tuple[sp.Symbol, ...] = ()

    def lie_derivative(self, field_vec: sp.Matrix) -> sp.Expr:
        """grad V . field (unexpanded sum: printers keep the structure)."""
        return sp.Add(*[g * field_vec[k] for k, g in enumerate(self.grad)])


def quadratic_candidate(der, sub_name: str) -> Candidate:
    sd = der.subsystems[sub_name]
    x = sp.Matrix(sd.symbols)
    V = sp.expand((x.T * sd.P * x)[0, 0])
    grad = [sp.expand(v) for v in (2 * sd.P * x)]
    return Candidate(sub_name, "quadratic", V, grad, {}, {"P": sd.P, "choice": getattr(sd, "choice", "")},
                     tuple(sd.symbols))


def neural_function_name(sub_name: str) -> str:
    return f"V_{sub_name}"


def neural_candidate(der, sub_name: str, layers: Sequence[tuple[np.ndarray, np.ndarray]],
                     activation: str = "tanh") -> Candidate:
    """layers: hidden layers then the final linear layer, as (W, b) with W of shape (out, in)."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"unsupported activation {activation!r}; supported: {', '.join(ACTIVATIONS)}")
    sd = der.subsystems[sub_name]
    checked = []
    n_in = len(sd.symbols)
    for k, (W, b) in enumerate(layers):
        W = np.asarray(W, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64).reshape(-1)
        if W.ndim != 2 or W.shape[1] != n_in or W.shape[0] != b.shape[0]:
            raise ValueError(f"layer {k} of {sub_name}: W {W.shape} and b {b.shape} do not chain from width {n_in}")
        if not (np.all(np.isfinite(W)) and np.all(np.isfinite(b))):
            raise ValueError(f"layer {k} of {sub_name} has non-finite weights")
        checked.append((W, b))
        n_in = W.shape[0]
    if n_in != 1:
        raise ValueError(f"the last layer of {sub_name} must have one output, has {n_in}")
    nf = NeuralFunction(neural_function_name(sub_name), tuple(sd.symbols), tuple(checked), activation)
    return Candidate(sub_name, "neural", nf.applied(), nf.gradient(), {nf.name: nf}, {"layers": len(checked)},
                     tuple(sd.symbols))


def polynomial_candidate(der, sub_name: str, terms: Sequence[tuple[str, Sequence[int]]]) -> Candidate:
    """terms: [(coef_text, [e_1, ..., e_n])] with exact decimal/fraction coefficient text."""
    sd = der.subsystems[sub_name]
    x = sd.symbols
    V = sp.Integer(0)
    for coef, exps in terms:
        if len(exps) != len(x) or any(int(e) != e or e < 0 for e in exps):
            raise ValueError(f"polynomial term {coef} {list(exps)} does not match the {len(x)} states of {sub_name}")
        c = Fraction(str(coef))
        V += sp.Rational(c.numerator, c.denominator) * sp.Mul(*[xi ** int(e) for xi, e in zip(x, exps)])
    V = sp.expand(V)
    return Candidate(sub_name, "polynomial", V, [sp.expand(sp.diff(V, xi)) for xi in x], {}, {"terms": list(terms)},
                     tuple(x))


def evaluate_candidate(cand: Candidate, point: Sequence[float]) -> float:
    """V at a point in float64 (for picking witnesses; never a proof)."""
    if cand.kind == "neural":
        nf = next(iter(cand.functions.values()))
        return float(mlp_forward(nf, np.asarray(point, dtype=np.float64)[None, :])[0])
    return float(cand.V.subs(dict(zip(cand.symbols, [sp.Float(p) for p in point]))))


def mlp_forward(nf: NeuralFunction, X: np.ndarray) -> np.ndarray:
    """V at many points (rows of X), float64."""
    h = X
    for W, b in nf.layers[:-1]:
        h = np.tanh(h @ W.T + b)
    W, b = nf.layers[-1]
    return (h @ W.T + b)[:, 0]
