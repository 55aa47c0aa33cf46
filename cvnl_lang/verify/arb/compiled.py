"""An expression compiled once into a list of operations and run on batches of leaves.

The sympy tree of a leaf test is walked once per obligation (here), not once per leaf: each
operation then acts on the forms of a whole batch (``forms``: arithmetic and functions,
``netforms``: networks and their derivatives). The node types are those of ``evaluate``'s
scalar evaluator, with the same meaning; a tree it cannot give a meaning to raises ValueError.
"""
from __future__ import annotations

from fractions import Fraction

import flint
import numpy as np
import sympy as sp
from sympy.core.function import AppliedUndef

from cvnl_lang import functions
from cvnl_lang.compiler.directional import split_directional

from . import forms, netforms
from .elementary import RULES
from .forms import Constant, ONE
from .network import bound_network, partial_position

arb = flint.arb
PREC = 106

# sympy function class -> (phi, dphi) of the table's arb rules (``elementary``)
_UNARY = {cls: (RULES[name].phi, RULES[name].dphi) for cls, name in functions.sympy_classes().items()}


def _rational(q: sp.Rational) -> arb:
    return arb(flint.fmpq(int(q.p), int(q.q)))


class Program:
    """Operations in dependency order; ``run`` gives the root's form over a batch."""

    def __init__(self, expr: sp.Expr, variables, functions: dict):
        flint.ctx.prec = PREC
        self.var_index = {v: k for k, v in enumerate(variables)}
        self.n = len(variables)
        self.functions = functions
        self.ops: list[tuple] = []
        self._memo: dict = {}
        self.root = self._build(expr)

    # ---- compilation ------------------------------------------------------------------------
    def _emit(self, key, op: tuple) -> int:
        self.ops.append(op)
        self._memo[key] = len(self.ops) - 1
        return self._memo[key]

    def _build(self, e) -> int:
        if e in self._memo:
            return self._memo[e]
        return self._emit(e, self._op(e))

    def _const(self, value: arb) -> tuple:
        return ("const", Constant(value))

    def _op(self, e) -> tuple:  # noqa: C901
        if isinstance(e, sp.Symbol):
            if e not in self.var_index:
                raise ValueError(f"symbol {e} is not a variable of the obligation")
            return ("var", self.var_index[e])
        if isinstance(e, (sp.Integer, sp.Rational, sp.Float)):
            return self._const(_rational(sp.Rational(e)))
        if e is sp.pi:
            return self._const(arb.pi())
        if e is sp.E:
            return self._const(ONE.exp())
        if isinstance(e, sp.Add):
            groups, rest = split_directional(e)
            terms = [self._push(app, coefs) for app, coefs in groups] + [self._build(a) for a in rest]
            return ("add", terms)
        if isinstance(e, sp.Mul):
            return ("mul", [self._build(a) for a in e.args])
        if isinstance(e, sp.Pow):
            return self._pow(e.base, e.exp)
        for fn, (phi, dphi) in _UNARY.items():
            if isinstance(e, fn):
                return ("unary", self._build(e.args[0]), phi, dphi)
        if isinstance(e, AppliedUndef):
            return ("value", self._network(e))
        if isinstance(e, sp.Derivative):
            app, k = partial_position(e)
            unit = [self._build(sp.Integer(1 if j == k else 0)) for j in range(len(app.args))]
            return ("push", self._network(app), unit)
        raise ValueError(f"unsupported expression {type(e).__name__}: {e}")

    def _pow(self, base, ex) -> tuple:
        b = self._build(base)
        if isinstance(ex, sp.Integer):
            n = int(ex)
            if n == 0:
                return self._const(ONE)
            if n == 1:
                return ("mul", [b])
            if n > 1:
                return ("pow", b, n)
            k = arb(n)
            return ("unary", b, lambda x: x ** n, lambda x: k * x ** (n - 1))
        if isinstance(ex, sp.Rational):
            q = _rational(ex)
            return ("unary", b, lambda x: x ** q, lambda x: q * x ** (q - 1))
        raise ValueError(f"unsupported power with exponent {ex}")

    def _network(self, app: AppliedUndef) -> int:
        key = ("network", app)
        if key in self._memo:
            return self._memo[key]
        nf = bound_network(app, self.functions)
        return self._emit(key, ("network", nf, [self._build(a) for a in app.args]))

    def _push(self, app: AppliedUndef, coefs: list) -> int:
        return self._emit(("push", app, tuple(coefs)),
                          ("push", self._network(app), [self._build(t) for t in coefs]))

    # ---- evaluation -------------------------------------------------------------------------
    def run(self, batch: forms.Batch) -> forms.Form:
        flint.ctx.prec = PREC
        vals: list = []
        for op in self.ops:
            vals.append(self._run(op, vals, batch))
        return forms.as_form(vals[self.root], batch)

    def _run(self, op: tuple, vals: list, batch: forms.Batch):
        kind = op[0]
        if kind == "var":
            return forms.variable(batch, op[1])
        if kind == "const":
            return op[1]
        if kind == "add":
            out = vals[op[1][0]]
            for k in op[1][1:]:
                out = forms.add(out, vals[k], batch)
            return out
        if kind == "mul":
            out = vals[op[1][0]]
            for k in op[1][1:]:
                out = forms.mul(out, vals[k], batch)
            return out
        if kind == "pow":
            return forms.power(vals[op[1]], op[2], batch)
        if kind == "unary":
            return forms.unary(vals[op[1]], op[2], op[3], batch)
        if kind == "network":
            return netforms.forward(op[1], [forms.as_form(vals[k], batch) for k in op[2]], batch.n)
        if kind == "value":
            return vals[op[1]].value
        if kind == "push":
            return netforms.push(vals[op[1]], [forms.as_form(vals[k], batch) for k in op[2]], batch.n)
        raise AssertionError(kind)


def passes(program: Program, lo: np.ndarray, hi: np.ndarray, constraint=None, bound: arb | None = None) -> np.ndarray:
    """Which leaves (rows of lo/hi) pass their test on the whole leaf: the goal's upper end <= bound
    (``bound`` given), or the constraint's enclosure misses [lo, hi] (``constraint`` given)."""
    f = program.run(forms.Batch(lo, hi))
    if constraint is None:
        return np.asarray(f.upper() <= bound, dtype=bool)
    out = np.zeros(len(lo), dtype=bool)
    if constraint.lo is not None:
        out |= np.asarray(f.upper() < exact_ball(constraint.lo), dtype=bool)
    if constraint.hi is not None:
        out |= np.asarray(f.lower() > exact_ball(constraint.hi), dtype=bool)
    return out


def exact_ball(q) -> arb:
    """A rational (Fraction, int, float) as an arb ball (exact when dyadic)."""
    q = Fraction(q)
    return arb(flint.fmpq(q.numerator, q.denominator))
