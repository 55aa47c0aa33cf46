"""Shared builders for the built-in verifier tests (no tests here)."""
from __future__ import annotations

import os
from fractions import Fraction

import numpy as np
import sympy as sp
import torch

from cvnl_lang.compiler.obligation import Constraint, NeuralFunction, Obligation

FUZZ_SCALE = float(os.environ.get("CVNL_FUZZ_SCALE", "1"))


def random_mlp(name, inputs, hidden, rng, scale=1.0):
    dims = [len(inputs)] + list(hidden) + [1]
    layers = tuple((rng.normal(size=(dims[i + 1], dims[i])) * scale / np.sqrt(dims[i]),
                    rng.normal(size=dims[i + 1]) * 0.3) for i in range(len(dims) - 1))
    return NeuralFunction(name, tuple(inputs), layers)


def mlp_value_grad(nf, pts: torch.Tensor):
    """Float64 reference V and grad V at points [N, n] via autograd (independent of the verifier)."""
    X = pts.detach().clone().requires_grad_(True)
    a = X
    for W, b in nf.layers[:-1]:
        a = torch.tanh(a @ torch.as_tensor(W).T + torch.as_tensor(b))
    W, b = nf.layers[-1]
    v = (a @ torch.as_tensor(W).T + torch.as_tensor(b))[:, 0]
    g, = torch.autograd.grad(v.sum(), X)
    return v.detach(), g


def random_poly(syms, degree, rng, terms=6, coef=3):
    e = sp.Integer(0)
    for _ in range(terms):
        powers = rng.integers(0, degree + 1, size=len(syms))
        while powers.sum() > degree:
            k = rng.integers(len(syms))
            powers[k] = max(0, powers[k] - 1)
        c = sp.Rational(int(rng.integers(-coef * 10, coef * 10 + 1)), 10)
        m = sp.Integer(1)
        for s, p in zip(syms, powers):
            m *= s ** int(p)
        e += c * m
    return sp.expand(e)


def box_of(syms, lo, hi):
    return {s: (Fraction(lo), Fraction(hi)) for s in syms}


def obligation(goal, syms, box, bound, region=(), functions=None, oid="t"):
    return Obligation(oid, "local", tuple(syms), box, tuple(region), goal,
                      None if bound is None else Fraction(bound), functions=functions or {})


def exact_value(expr, point: dict, functions=None):
    """A rigorous ball of expr at a point (arb; independent of the torch path)."""
    from cvnl_lang.verify.arb.evaluate import BoxEvaluator
    syms = sorted(expr.free_symbols | set(), key=str)
    syms = [s for s in syms if isinstance(s, sp.Symbol)]
    vals = [point[str(s)] for s in syms]
    ev = BoxEvaluator(syms, vals, vals, functions or {})
    X, _ = ev.eval(expr)
    return X


def confirm_counterexample(ob: Obligation, point: dict) -> bool:
    """Independent confirmation: point in the exact box, constraints hold, goal > bound (arb)."""
    import flint
    from cvnl_lang.verify.arb.evaluate import BoxEvaluator
    vals = [point[str(v)] for v in ob.variables]
    if not all(Fraction(ob.box[v][0]) <= Fraction(x) <= Fraction(ob.box[v][1]) for v, x in zip(ob.variables, vals)):
        return False
    ev = BoxEvaluator(ob.variables, vals, vals, ob.functions)
    q = lambda f: flint.arb(flint.fmpq(f.numerator, f.denominator))  # noqa: E731
    for c in ob.region:
        X, _ = ev.eval(c.expr)
        if c.lo is not None and not X >= q(Fraction(c.lo)):
            return False
        if c.hi is not None and not X <= q(Fraction(c.hi)):
            return False
    X, _ = ev.eval(ob.goal)
    return bool(X > q(Fraction(ob.bound)))


__all__ = ["random_mlp", "mlp_value_grad", "random_poly", "box_of", "obligation", "confirm_counterexample",
           "Constraint", "FUZZ_SCALE", "exact_value"]
