"""The model and candidates as the checker reads them from certificate.json, rebuilt node by node.

Nothing here is shared with the compiler but the table of function names (cvnl_lang.functions):
the IR's JSON expressions become sympy through this module's own translator (exact rationals from the decimal text, never ``sympify``), and each
candidate's V is rebuilt from the certificate's exact data (P, the network's float64 weights, the
polynomial's terms).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import sympy as sp

from cvnl_lang import functions
from cvnl_lang.compiler.obligation import NeuralFunction

from .errors import CheckFailure

_FUNCS = functions.sympy_functions()
_MAX_NUMBER_TEXT = 400


def exact(text, what: str = "number") -> Fraction:
    """An exact rational from certificate text ("p/q", "-1", "0.04", "1e-4")."""
    if isinstance(text, bool) or not isinstance(text, (str, int)) or len(str(text)) > _MAX_NUMBER_TEXT:
        raise CheckFailure("certificate", f"{what}: not an exact number: {text!r}")
    try:
        return Fraction(text)
    except (ValueError, ZeroDivisionError) as e:
        raise CheckFailure("certificate", f"{what}: not an exact number: {text!r}") from e


def symbol(subsystem: str, state: str) -> sp.Symbol:
    return sp.Symbol(f"{subsystem}.{state}", real=True)


def ir_expr(d) -> sp.Expr:
    if not isinstance(d, dict):
        raise CheckFailure("model", f"malformed expression {d!r}")
    if "num" in d:
        q = exact(d["num"], "model number")
        return sp.Rational(q.numerator, q.denominator)
    if "var" in d:
        sub, state = d["var"]
        return symbol(str(sub), str(state))
    if "neg" in d:
        return -ir_expr(d["neg"])
    if "call" in d:
        if d["call"] not in _FUNCS:
            raise CheckFailure("model", f"unknown function {d['call']!r}")
        return _FUNCS[d["call"]](*[ir_expr(a) for a in d["args"]])
    a, b = (ir_expr(x) for x in d["args"])
    op = d.get("op")
    if op == "+":
        return a + b
    if op == "-":
        return a - b
    if op == "*":
        return a * b
    if op == "/":
        return a / b
    if op == "^":
        return a ** b
    raise CheckFailure("model", f"unknown operator {op!r}")


@dataclass
class Subsystem:
    name: str
    symbols: list[sp.Symbol]
    box: dict[sp.Symbol, tuple[Fraction, Fraction]]
    f: sp.Matrix


@dataclass
class Candidate:
    kind: str
    subsystem: str
    V: sp.Expr
    grad: list[sp.Expr]
    functions: dict[str, NeuralFunction] = field(default_factory=dict)
    P: sp.Matrix | None = None


@dataclass
class Model:
    names: list[str]
    subsystems: dict[str, Subsystem]
    couplings: dict[tuple[str, str], sp.Matrix]    # (target, source) -> G_ts (one row per target state)
    eps: Fraction
    candidates: dict[str, dict[str, Candidate]]    # kind -> subsystem -> candidate


def read_model(cert: dict) -> Model:
    try:
        m = cert["model"]
        subs, names = {}, []
        for s in m["subsystems"]:
            n = str(s["name"])
            syms = [symbol(n, st["name"]) for st in s["states"]]
            box = {x: (exact(st["lo"], "domain"), exact(st["hi"], "domain")) for x, st in zip(syms, s["states"])}
            f = sp.Matrix([ir_expr(s["equations"][st["name"]]) for st in s["states"]])
            subs[n] = Subsystem(n, syms, box, f)
            names.append(n)
        couplings: dict = {}
        for c in m["couplings"]:
            t, src = str(c["target"]), str(c["source"])
            states = [st.name.split(".", 1)[1] for st in subs[t].symbols]
            G = couplings.setdefault((t, src), sp.zeros(len(states), 1))
            G[states.index(c["state"]), 0] += ir_expr(c["expr"])
        eps = exact(m["strategy"]["margin"], "margin")
        if eps <= 0:
            raise CheckFailure("model", "the decrease margin must be positive")
        cands = {kind: {n: candidate(kind, subs[n], data) for n, data in per.items()}
                 for kind, per in cert["candidates"].items()}
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise CheckFailure("certificate", f"malformed model or candidates: {type(e).__name__}: {e}") from e
    return Model(names, subs, couplings, eps, cands)


def candidate(kind: str, sub: Subsystem, data: dict) -> Candidate:
    x = sp.Matrix(sub.symbols)
    if kind == "quadratic":
        P = sp.Matrix([[_rational(v) for v in row] for row in data["P"]])
        if P.shape != (len(sub.symbols),) * 2 or P != P.T:
            raise CheckFailure("candidates", f"P of {sub.name} is not a symmetric {len(sub.symbols)}-square matrix")
        V = sp.expand((x.T * P * x)[0, 0])
        return Candidate(kind, sub.name, V, [sp.diff(V, s) for s in sub.symbols], P=P)
    if kind == "neural":
        net = data["network"]
        inputs = tuple(sp.Symbol(str(s), real=True) for s in net["inputs"])
        if list(inputs) != sub.symbols:
            raise CheckFailure("candidates", f"the network of {sub.name} does not read its states in order")
        layers = tuple((np.array(L["W"], dtype=np.float64), np.array(L["b"], dtype=np.float64).reshape(-1))
                       for L in net["layers"])
        nf = NeuralFunction(str(net["name"]), inputs, layers, str(net.get("activation", "tanh")))
        V = nf.applied()
        return Candidate(kind, sub.name, V, nf.gradient(), {nf.name: nf})
    if kind == "polynomial":
        poly = data["polynomial"]
        by_name = {s.name.split(".", 1)[1]: s for s in sub.symbols}
        xs = [by_name[v] for v in poly["variables"]]
        V = sp.Integer(0)
        for coef, expo in poly["terms"]:
            c = exact(coef, "polynomial coefficient")
            V += sp.Rational(c.numerator, c.denominator) * sp.Mul(*[v ** int(e) for v, e in zip(xs, expo)])
        V = sp.expand(V)
        return Candidate(kind, sub.name, V, [sp.diff(V, s) for s in sub.symbols])
    raise CheckFailure("candidates", f"unknown candidate kind {kind!r}")


def _rational(text) -> sp.Rational:
    q = exact(text, "matrix entry")
    return sp.Rational(q.numerator, q.denominator)


def same_network(a: NeuralFunction, b: NeuralFunction) -> bool:
    return (a.activation == b.activation and tuple(a.inputs) == tuple(b.inputs) and len(a.layers) == len(b.layers)
            and all(np.asarray(Wa).shape == np.asarray(Wb).shape and np.array_equal(Wa, Wb)
                    and np.asarray(ba).reshape(-1).shape == np.asarray(bb).reshape(-1).shape
                    and np.array_equal(np.asarray(ba).reshape(-1), np.asarray(bb).reshape(-1))
                    for (Wa, ba), (Wb, bb) in zip(a.layers, b.layers)))
