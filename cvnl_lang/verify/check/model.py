"""The model and candidates as the checker reads them from certificate.json, rebuilt node by node.

Nothing here is shared with the compiler but the table of function names (cvnl_lang.functions)
and the language's size limits: the IR's JSON expressions become sympy through this module's own
translator (exact rationals from the decimal text, never ``sympify``), and each candidate's V is
rebuilt from the certificate's exact data (P, the network's float64 weights, the polynomial's terms).

The reader re-validates every rule of the front end that the argument relies on (the front end
checked them too, but the certificate is plain JSON that anyone can edit), each failure naming
its rule (``model rule <name>``):
  names       subsystem and state names are identifiers, so "S.x" symbols cannot collide;
  unique      no subsystem declared twice, no state declared twice in a subsystem;
  domain      each state's box [lo, hi] is finite, exact, within the language's bound, lo < 0 < hi;
  equations   exactly one equation per state, and nothing else;
  scope       an equation of S reads only S's states; a coupling T <- U reads only T's and U's
              states (the argument differentiates f_S in S's states and G_TU in T's and U's, so
              a term in any other state would be invisible to it);
  endpoints   a coupling's target and source are declared subsystems and differ;
  writes      a coupling adds to a state of its target;
  numbers     every number is exact and finite; every function is in the table, with one
              argument; a constant exponent is at most the language's bound.
Several couplings of one (target, source, state) add up, as the language's ``der x += ...`` means:
each reader of the certificate sums them the same way, so a repeated entry is another model, not
an ambiguity.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import sympy as sp

from cvnl_lang import functions
from cvnl_lang.compiler.obligation import NeuralFunction
from cvnl_lang.semantics.values import MAX_DOMAIN_BOUND, MAX_EXPONENT

from .errors import CheckFailure
from .linalg import is_pd, to_fraction

_FUNCS = functions.sympy_functions()
_MAX_NUMBER_TEXT = 400
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_BINARY = {"+": lambda a, b: a + b, "-": lambda a, b: a - b, "*": lambda a, b: a * b, "/": lambda a, b: a / b}


def exact(text, what: str = "number") -> Fraction:
    """An exact, finite rational from certificate text ("p/q", "-1", "0.04", "1e-4")."""
    if isinstance(text, bool) or not isinstance(text, (str, int)) or len(str(text)) > _MAX_NUMBER_TEXT:
        raise CheckFailure("certificate", f"{what}: not a finite exact number: {text!r}")
    try:
        return Fraction(text)
    except (ValueError, ZeroDivisionError, OverflowError) as e:
        raise CheckFailure("certificate", f"{what}: not a finite exact number: {text!r}") from e


def symbol(subsystem: str, state: str) -> sp.Symbol:
    return sp.Symbol(f"{subsystem}.{state}", real=True)


def _rule(name: str, message: str) -> CheckFailure:
    return CheckFailure("model", f"model rule {name}: {message}")


def _model_number(text, what: str, rule: str) -> Fraction:
    try:
        return exact(text, what)
    except CheckFailure as e:
        raise _rule(rule, e.message) from None


def ir_expr(d, scope: dict[tuple[str, str], sp.Symbol], where: str, allowed: str) -> sp.Expr:
    """The sympy form of one IR expression that may read only the states in ``scope``
    ((subsystem, state) -> symbol); ``where`` and ``allowed`` word the scope rule's message."""
    def walk(d):
        if not isinstance(d, dict):
            raise _rule("numbers", f"malformed expression {str(d)[:80]!r} in {where}")
        if "num" in d:
            q = _model_number(d["num"], f"a number in {where}", "numbers")
            return sp.Rational(q.numerator, q.denominator)
        if "var" in d:
            ref = d["var"]
            if not (isinstance(ref, list) and len(ref) == 2 and all(isinstance(r, str) for r in ref)):
                raise _rule("scope", f"malformed state reference {str(ref)[:80]!r} in {where}")
            if tuple(ref) not in scope:
                raise _rule("scope", f"{where} reads {ref[0]}.{ref[1]}, which is not {allowed}")
            return scope[tuple(ref)]
        if "neg" in d:
            return -walk(d["neg"])
        args = d.get("args")
        if "call" in d:
            if d["call"] not in _FUNCS:
                raise _rule("numbers", f"unknown function {str(d['call'])[:40]!r} in {where}")
            if not (isinstance(args, list) and len(args) == 1):
                raise _rule("numbers", f"{d['call']} takes one argument in {where}")
            return _FUNCS[d["call"]](walk(args[0]))
        op = d.get("op")
        if not (isinstance(args, list) and len(args) == 2) or (op not in _BINARY and op != "^"):
            raise _rule("numbers", f"unknown operator {str(op)[:20]!r} or arguments in {where}")
        a, b = walk(args[0]), walk(args[1])
        if op != "^":
            return _BINARY[op](a, b)
        if b.is_number and not abs(b) <= MAX_EXPONENT:
            raise _rule("numbers", f"the exponent {b} in {where} exceeds {MAX_EXPONENT} in magnitude")
        return a ** b
    return walk(d)


def _name(text, what: str) -> str:
    if not isinstance(text, str) or not _IDENTIFIER.match(text):
        raise _rule("names", f"{what} {str(text)[:40]!r} is not an identifier")
    return text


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
        subs: dict[str, Subsystem] = {}
        for s in m["subsystems"]:
            sub = _subsystem(s, subs)
            subs[sub.name] = sub
        couplings: dict = {}
        for c in m["couplings"]:
            t, src, G_row, expr = _coupling(c, subs)
            G = couplings.setdefault((t, src), sp.zeros(len(subs[t].symbols), 1))
            G[G_row, 0] += expr
        eps = exact(m["strategy"]["margin"], "margin")
        if eps <= 0:
            raise CheckFailure("model", "the decrease margin must be positive")
        cands = {kind: {n: candidate(kind, subs[n], data) for n, data in per.items()}
                 for kind, per in cert["candidates"].items()}
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        raise CheckFailure("certificate", f"malformed model or candidates: {type(e).__name__}: {e}") from e
    return Model(list(subs), subs, couplings, eps, cands)


def _subsystem(s: dict, declared: dict) -> Subsystem:
    n = _name(s["name"], "the subsystem name")
    if n in declared:
        raise _rule("unique", f"subsystem {n} is declared twice")
    states = [_name(st["name"], f"a state name of {n}") for st in s["states"]]
    if not states:
        raise _rule("unique", f"subsystem {n} declares no states")
    if len(set(states)) != len(states):
        raise _rule("unique", f"a state of {n} is declared twice")
    syms = [symbol(n, st) for st in states]
    box = {}
    for x, st in zip(syms, s["states"]):
        lo, hi = (_model_number(st[k], f"the domain of {x}", "domain") for k in ("lo", "hi"))
        if not (-MAX_DOMAIN_BOUND <= lo < 0 < hi <= MAX_DOMAIN_BOUND):
            raise _rule("domain", f"the domain [{lo}, {hi}] of {x} must contain 0 inside and lie within "
                        f"[-{MAX_DOMAIN_BOUND}, {MAX_DOMAIN_BOUND}]")
        box[x] = (lo, hi)
    equations = s["equations"]
    if not isinstance(equations, dict) or set(equations) != set(states):
        raise _rule("equations", f"subsystem {n} needs exactly one equation per state {states}, "
                    f"found {sorted(map(str, equations)) if isinstance(equations, dict) else equations!r}")
    scope = {(n, st): x for st, x in zip(states, syms)}
    f = sp.Matrix([ir_expr(equations[st], scope, f"the equation of {n}.{st}", f"a state of {n}")
                   for st in states])
    return Subsystem(n, syms, box, f)


def _coupling(c: dict, subs: dict) -> tuple[str, str, int, sp.Expr]:
    t, src = c["target"], c["source"]
    if t not in subs or src not in subs:
        missing = t if t not in subs else src
        raise _rule("endpoints", f"the coupling {t} <- {src} names {str(missing)[:40]!r}, which is not a "
                    "declared subsystem")
    if t == src:
        raise _rule("endpoints", f"a coupling connects two different subsystems, not {t} to itself")
    states = [x.name.split(".", 1)[1] for x in subs[t].symbols]
    if c["state"] not in states:
        raise _rule("writes", f"the coupling {t} <- {src} adds to {str(c['state'])[:40]!r}, which is not a "
                    f"state of its target {t} ({', '.join(states)})")
    scope = {(n, x.name.split(".", 1)[1]): x for n in (t, src) for x in subs[n].symbols}
    expr = ir_expr(c["expr"], scope, f"the coupling {t} <- {src}", f"a state of {t} or {src}")
    return t, src, states.index(c["state"]), expr


def candidate(kind: str, sub: Subsystem, data: dict) -> Candidate:
    x = sp.Matrix(sub.symbols)
    if kind == "quadratic":
        P = sp.Matrix([[_rational(v) for v in row] for row in data["P"]])
        if P.shape != (len(sub.symbols),) * 2 or P != P.T:
            raise CheckFailure("candidates", f"P of {sub.name} is not a symmetric {len(sub.symbols)}-square matrix")
        # every step reads {x'Px <= c} as a bounded ellipsoid (its projections |x_k|^2 <= c (P^-1)_kk)
        if not is_pd([[to_fraction(v) for v in row] for row in P.tolist()]):
            raise CheckFailure("candidates", f"P of {sub.name} is not positive definite")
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
