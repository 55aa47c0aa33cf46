"""SystemIR: the lowered, checked model every later pass consumes.

Pure Python (no sympy, no torch), JSON round-trippable and deterministic, so `cvnlc compile`
writes byte-identical `ir.json` and tests can build an IR by hand.

Expressions are a small tree. Numbers keep the user's exact decimal text (``Num("0.04")``);
their value is ``Fraction(text)``, never a rounded float. Template parameters are substituted
at lowering, so IR expressions contain only numbers, state references and operations.
State references are qualified: ``Var("S1", "x2")``. Subsystem equations reference only their
own subsystem; couplings reference exactly their target and source.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Union

from cvnl_lang import functions as _functions
from cvnl_lang.diagnostics import Span

IR_VERSION = 1

FUNCTIONS = _functions.names()  # the elementary functions a model may call (cvnl_lang/functions.py)
BINARY_OPS = ("+", "-", "*", "/")


# ---------------------------------------------------------------- expressions
@dataclass(frozen=True)
class Num:
    text: str  # exact decimal text as written (or produced by exact arithmetic), e.g. "0.04", "-1", "3/4"

    @property
    def value(self) -> Fraction:
        return Fraction(self.text)


@dataclass(frozen=True)
class Var:
    subsystem: str
    state: str


@dataclass(frozen=True)
class Neg:
    arg: "Expr"


@dataclass(frozen=True)
class Bin:
    op: str  # one of BINARY_OPS
    left: "Expr"
    right: "Expr"


@dataclass(frozen=True)
class Pow:
    base: "Expr"
    exponent: "Expr"


@dataclass(frozen=True)
class Call:
    fn: str  # one of FUNCTIONS
    args: tuple["Expr", ...]


Expr = Union[Num, Var, Neg, Bin, Pow, Call]


def expr_to_json(e: Expr) -> Any:
    if isinstance(e, Num):
        return {"num": e.text}
    if isinstance(e, Var):
        return {"var": [e.subsystem, e.state]}
    if isinstance(e, Neg):
        return {"neg": expr_to_json(e.arg)}
    if isinstance(e, Bin):
        return {"op": e.op, "args": [expr_to_json(e.left), expr_to_json(e.right)]}
    if isinstance(e, Pow):
        return {"op": "^", "args": [expr_to_json(e.base), expr_to_json(e.exponent)]}
    if isinstance(e, Call):
        return {"call": e.fn, "args": [expr_to_json(a) for a in e.args]}
    raise TypeError(f"not an IR expression: {e!r}")


def expr_from_json(d: Any) -> Expr:
    if "num" in d:
        return Num(d["num"])
    if "var" in d:
        return Var(d["var"][0], d["var"][1])
    if "neg" in d:
        return Neg(expr_from_json(d["neg"]))
    if "call" in d:
        return Call(d["call"], tuple(expr_from_json(a) for a in d["args"]))
    a, b = (expr_from_json(x) for x in d["args"])
    if d["op"] == "^":
        return Pow(a, b)
    return Bin(d["op"], a, b)


def expr_vars(e: Expr) -> set[Var]:
    if isinstance(e, Var):
        return {e}
    if isinstance(e, Num):
        return set()
    if isinstance(e, Neg):
        return expr_vars(e.arg)
    if isinstance(e, Bin):
        return expr_vars(e.left) | expr_vars(e.right)
    if isinstance(e, Pow):
        return expr_vars(e.base) | expr_vars(e.exponent)
    if isinstance(e, Call):
        out: set[Var] = set()
        for a in e.args:
            out |= expr_vars(a)
        return out
    raise TypeError(e)


def expr_functions(e: Expr) -> set[str]:
    if isinstance(e, (Num, Var)):
        return set()
    if isinstance(e, Neg):
        return expr_functions(e.arg)
    if isinstance(e, Bin):
        return expr_functions(e.left) | expr_functions(e.right)
    if isinstance(e, Pow):
        return expr_functions(e.base) | expr_functions(e.exponent)
    if isinstance(e, Call):
        out = {e.fn}
        for a in e.args:
            out |= expr_functions(a)
        return out
    raise TypeError(e)


# ---------------------------------------------------------------- model
@dataclass(frozen=True)
class StateIR:
    name: str
    lo: str  # exact decimal text of the domain box bound
    hi: str
    span: Span | None = None


@dataclass(frozen=True)
class SubsystemIR:
    name: str  # file-name safe, as `cvnlc check --json` prints it: S[1] -> "S1"
    template: str | None
    params: dict[str, Any]  # parameter name -> exact decimal text (or nested lists of them)
    states: tuple[StateIR, ...]
    equations: dict[str, Expr]  # state name -> right-hand side f_i (references Var(name, state))
    span: Span | None = None

    @property
    def state_names(self) -> list[str]:
        return [s.name for s in self.states]

    @property
    def dim(self) -> int:
        return len(self.states)


@dataclass(frozen=True)
class CouplingIR:
    target: str  # subsystem i
    source: str  # subsystem j
    state: str   # the state equation of i that receives the term
    expr: Expr   # G_ij component; references only target and source states
    span: Span | None = None


@dataclass(frozen=True)
class LyapunovIR:
    """One Lyapunov candidate for a set of subsystems.

    kind: "quadratic" (settings: {"Q": "identity" | [[text]]}),
          "neural" (settings: hidden, activation, zubov {alpha, psi}, training {...}),
          "polynomial" (settings: {"terms": {subsystem: [[coef_text, [exp...]], ...]}}),
          "weights" (settings: {"path": resolved path, "format": "pt"|"npz"|"dir"}),
          "sos" (settings: degree, multiplier_degree, ...).
    """

    kind: str
    subsystems: tuple[str, ...]
    settings: dict[str, Any]
    span: Span | None = None


@dataclass(frozen=True)
class StrategyIR:
    solver: str = "builtin"
    margin: str = "1e-4"      # epsilon: required decrease, as exact text
    delta: str = "1e-4"       # dReal precision
    steps: tuple[str, ...] = ("local", "reach(quadratic)", "reach(neural)")
    options: dict[str, Any] = field(default_factory=dict)  # tolerances, iteration caps, timeout, solver options
    levels: dict[str, Any] | None = None  # fixed levels to check instead of search (LEVELS.json shape)
    span: Span | None = None


@dataclass(frozen=True)
class SystemIR:
    network: str
    subsystems: tuple[SubsystemIR, ...]
    couplings: tuple[CouplingIR, ...]
    lyapunov: tuple[LyapunovIR, ...]
    strategy: StrategyIR
    source: str | None = None

    def subsystem(self, name: str) -> SubsystemIR:
        for s in self.subsystems:
            if s.name == name:
                return s
        raise KeyError(name)

    def couplings_into(self, target: str) -> list[CouplingIR]:
        return [c for c in self.couplings if c.target == target]

    def lyapunov_for(self, subsystem: str, kind: str) -> LyapunovIR | None:
        found = None
        for ly in self.lyapunov:  # later declarations override earlier ones
            if ly.kind == kind and subsystem in ly.subsystems:
                found = ly
        return found

    # -- serialisation (deterministic: sorted keys, fixed order of lists)
    def to_json(self, *, with_spans: bool = True) -> dict:
        sp = (lambda s: s.to_json() if (s is not None and with_spans) else None)
        return {
            "ir_version": IR_VERSION,
            "network": self.network,
            "source": self.source if with_spans else None,
            "subsystems": [
                {"name": s.name, "template": s.template, "params": s.params,
                 "states": [{"name": st.name, "lo": st.lo, "hi": st.hi, "span": sp(st.span)} for st in s.states],
                 "equations": {k: expr_to_json(v) for k, v in s.equations.items()},
                 "span": sp(s.span)}
                for s in self.subsystems],
            "couplings": [
                {"target": c.target, "source": c.source, "state": c.state, "expr": expr_to_json(c.expr),
                 "span": sp(c.span)} for c in self.couplings],
            "lyapunov": [
                {"kind": l.kind, "subsystems": list(l.subsystems), "settings": l.settings, "span": sp(l.span)}
                for l in self.lyapunov],
            "strategy": {"solver": self.strategy.solver, "margin": self.strategy.margin,
                         "delta": self.strategy.delta, "steps": list(self.strategy.steps),
                         "options": self.strategy.options, "levels": self.strategy.levels,
                         "span": sp(self.strategy.span)},
        }

    def dumps(self, *, with_spans: bool = True) -> str:
        return json.dumps(self.to_json(with_spans=with_spans), indent=2, sort_keys=True) + "\n"

    @staticmethod
    def from_json(d: dict) -> "SystemIR":
        sp = Span.from_json
        subs = tuple(
            SubsystemIR(s["name"], s.get("template"), s.get("params", {}),
                        tuple(StateIR(st["name"], st["lo"], st["hi"], sp(st.get("span"))) for st in s["states"]),
                        {k: expr_from_json(v) for k, v in s["equations"].items()}, sp(s.get("span")))
            for s in d["subsystems"])
        cps = tuple(CouplingIR(c["target"], c["source"], c["state"], expr_from_json(c["expr"]), sp(c.get("span")))
                    for c in d["couplings"])
        lys = tuple(LyapunovIR(l["kind"], tuple(l["subsystems"]), l["settings"], sp(l.get("span")))
                    for l in d["lyapunov"])
        st = d["strategy"]
        strat = StrategyIR(st["solver"], st["margin"], st["delta"], tuple(st["steps"]), st.get("options", {}),
                           st.get("levels"), sp(st.get("span")))
        return SystemIR(d["network"], subs, cps, lys, strat, d.get("source"))

    @staticmethod
    def loads(text: str) -> "SystemIR":
        return SystemIR.from_json(json.loads(text))
