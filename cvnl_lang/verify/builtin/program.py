"""sympy expression -> flat expression program (a DAG with shared subexpressions).

The program is what the torch evaluators run on batches of boxes. Nodes are appended in
topological order; identical sympy subexpressions (sympy hash-conses them) map to one node, and
every application of a neural function ``V_S1(x1, x2)`` -- value and all partial derivatives --
shares one ``mlp`` node, so a box pays for one forward/backward pass per network. A sum
``t_1 dV/dx_1 + ... + t_n dV/dx_n`` (a Lie derivative) becomes one ``mlp_dir`` node: the directional
derivative along (t_1, ..., t_n), which the evaluators push forward through the network.

Constants become exact enclosures: a Rational like 1/10 enters as [down(0.1), up(0.1)], the two
float64 neighbours around the exact value (a float64-representable constant is a point).
Nothing here evaluates or parses user text; unsupported sympy nodes raise
:class:`UnsupportedExpression` naming the node.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import sympy as sp
from sympy.core.function import AppliedUndef

from cvnl_lang import functions as _functions
from cvnl_lang.compiler.directional import split_directional
from cvnl_lang.compiler.obligation import NeuralFunction

# sympy function class -> op; every table function is an op (sqrt too, built from x**(1/2) in _pow)
UNARY = _functions.sympy_classes()


class UnsupportedExpression(ValueError):
    """The expression uses a construct the built-in verifier cannot enclose."""


@dataclass(frozen=True)
class Node:
    op: str                 # const var add neg mul powi inv, a function of cvnl_lang.functions, mlp mlp_out mlp_dir
    args: tuple[int, ...]   # indices of earlier nodes; mlp_dir: (mlp node, t_1, ..., t_n)
    data: Any = None        # const: (lo, hi); var: index; powi: n; mlp: NeuralFunction; mlp_out: k


@dataclass
class Program:
    variables: tuple[sp.Symbol, ...]
    nodes: list[Node] = field(default_factory=list)
    outputs: list[int] = field(default_factory=list)   # goal first, then one per region constraint

    @property
    def n_vars(self) -> int:
        return len(self.variables)

    def grad_used(self, mlp_node: int) -> bool:
        """Does any node read the network's gradient (a partial or a directional derivative)?
        When none does, the evaluators skip the network's backward pass."""
        return any((nd.op == "mlp_out" and nd.data != 0 or nd.op == "mlp_dir") and nd.args[0] == mlp_node
                   for nd in self.nodes)


def fraction_enclosure(q: Fraction) -> tuple[float, float]:
    """The tightest float64 interval containing the exact rational q."""
    try:
        f = float(q)  # correctly rounded (CPython int/int true division)
    except OverflowError:   # |q| beyond the float range: the enclosure reaches to infinity
        f = math.inf if q > 0 else -math.inf
    if math.isinf(f):
        return (math.nextafter(math.inf, 0.0), math.inf) if q > 0 else (-math.inf, math.nextafter(-math.inf, 0.0))
    exact = Fraction(f)
    if exact == q:
        return f, f
    if exact < q:
        return f, math.nextafter(f, math.inf)
    return math.nextafter(f, -math.inf), f


def sympy_number_fraction(e: sp.Expr) -> Fraction:
    if isinstance(e, sp.Integer):
        return Fraction(int(e))
    if isinstance(e, sp.Rational):
        return Fraction(int(e.p), int(e.q))
    if isinstance(e, sp.Float):
        r = sp.Rational(e)  # the exact binary value of the Float
        return Fraction(int(r.p), int(r.q))
    raise UnsupportedExpression(f"not a number: {e!r}")


class _Builder:
    def __init__(self, variables, functions: dict[str, NeuralFunction]):
        self.prog = Program(tuple(variables))
        self.var_index = {v: i for i, v in enumerate(variables)}
        self.functions = functions
        self.memo: dict[Any, int] = {}

    def add(self, op, args=(), data=None, key=None) -> int:
        key = key if key is not None else (op, args, data if op in ("const", "var", "powi", "mlp_out") else id(data))
        if key in self.memo:
            return self.memo[key]
        self.prog.nodes.append(Node(op, tuple(args), data))
        idx = len(self.prog.nodes) - 1
        self.memo[key] = idx
        return idx

    def const(self, q: Fraction) -> int:
        return self.add("const", (), fraction_enclosure(q))

    def fold(self, op: str, items: list[int]) -> int:
        acc = items[0]
        for it in items[1:]:
            acc = self.add(op, (acc, it))
        return acc

    def build(self, e: sp.Expr) -> int:
        if e in self.memo:
            return self.memo[e]
        idx = self._build(e)
        self.memo[e] = idx
        return idx

    def _build(self, e):  # noqa: C901 - one dispatch table
        if isinstance(e, sp.Symbol):
            if e not in self.var_index:
                raise UnsupportedExpression(f"symbol {e} is not a variable of the obligation")
            return self.add("var", (), self.var_index[e])
        if isinstance(e, (sp.Integer, sp.Rational, sp.Float)):
            return self.const(sympy_number_fraction(e))
        if e is sp.pi or e is sp.E:
            v = math.pi if e is sp.pi else math.e
            return self.add("const", (), (math.nextafter(v, -math.inf), math.nextafter(v, math.inf)))
        if isinstance(e, sp.Add):
            groups, rest = split_directional(e)
            # grad F . t as one directional derivative through the network (see directional.py)
            terms = [self.add("mlp_dir", (self._mlp(app),) + tuple(self.build(t) for t in coefs))
                     for app, coefs in groups]
            return self.fold("add", terms + [self.build(a) for a in rest])
        if isinstance(e, sp.Mul):
            coeff, rest = e.as_coeff_Mul()
            if coeff == -1:
                return self.add("neg", (self.build(rest),))
            return self.fold("mul", [self.build(a) for a in e.args])
        if isinstance(e, sp.Pow):
            return self._pow(e.base, e.exp)
        for fn, name in UNARY.items():
            if isinstance(e, fn):
                return self.add(name, (self.build(e.args[0]),))
        if isinstance(e, AppliedUndef):
            return self.add("mlp_out", (self._mlp(e),), 0)
        if isinstance(e, sp.Derivative):
            return self._derivative(e)
        raise UnsupportedExpression(f"unsupported expression node {type(e).__name__}: {e}")

    def _pow(self, base, expo):
        if isinstance(expo, sp.Integer):
            n = int(expo)
            b = self.build(base)
            if n == 0:
                return self.const(Fraction(1))
            if n == 1:
                return b
            p = b if abs(n) == 1 else self.add("powi", (b,), abs(n))
            return self.add("inv", (p,)) if n < 0 else p
        if isinstance(expo, sp.Rational) and expo.q == 2 and expo.p in (1, -1):
            s = self.add("sqrt", (self.build(base),))
            return s if expo.p == 1 else self.add("inv", (s,))
        # general power: base**e = exp(e * log(base)), defined for base > 0 (log enforces it)
        return self.add("exp", (self.add("mul", (self.build(expo), self.add("log", (self.build(base),)))),))

    def _mlp(self, app: AppliedUndef) -> int:
        name = type(app).__name__
        if name not in self.functions:
            raise UnsupportedExpression(f"function {name} has no bound weights")
        nf = self.functions[name]
        if len(app.args) != len(nf.inputs):
            raise UnsupportedExpression(f"{name} takes {len(nf.inputs)} arguments, got {len(app.args)}")
        if nf.activation != "tanh":
            raise UnsupportedExpression(f"activation {nf.activation!r} of {name} is not supported")
        args = tuple(self.build(a) for a in app.args)
        return self.add("mlp", args, nf, key=("mlp", name, args))

    def _derivative(self, d: sp.Derivative) -> int:
        fn = d.expr
        if not isinstance(fn, AppliedUndef) or len(d.variable_count) != 1 or d.variable_count[0][1] != 1:
            raise UnsupportedExpression(f"only first partial derivatives of a neural function are supported: {d}")
        wrt = d.variable_count[0][0]
        if not all(isinstance(a, sp.Symbol) for a in fn.args) or len(set(fn.args)) != len(fn.args):
            raise UnsupportedExpression(f"derivative of {fn} needs distinct symbol arguments")
        if wrt not in fn.args:
            return self.const(Fraction(0))
        return self.add("mlp_out", (self._mlp(fn),), 1 + fn.args.index(wrt))


def compile_program(variables, outputs: list[sp.Expr], functions: dict[str, NeuralFunction]) -> Program:
    """Compile ``outputs`` (goal first, then region constraint expressions) into one shared DAG."""
    b = _Builder(variables, functions)
    for e in outputs:
        if isinstance(e, (int, Fraction)):
            e = sp.Rational(Fraction(e).numerator, Fraction(e).denominator)
        b.prog.outputs.append(b.build(e))
    return b.prog
