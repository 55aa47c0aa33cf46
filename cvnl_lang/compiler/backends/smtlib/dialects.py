"""What each target solver accepts (see the issue and the solvers' manuals).

- dreal: native transcendental functions (tanh, exp, sin ...), ``(set-logic QF_NRA)``, ``(set-option :precision
  0.0001)`` (decimal point required). Neurons are shared by define-fun macros *with arguments* only: dReal turns a
  0-ary define-fun or a let into a delta-relaxed equality, which would weaken the formula.
- z3: logic ALL; no exponent literals. Standard SMT-LIB has no tanh/exp/sin, so the file declares them
  (``(declare-fun tanh (Real) Real)``) and lists them in the header (``; uninterpreted: tanh``). An older z3 then
  treats them as uninterpreted, which keeps ``unsat`` sound (it holds for every interpretation); z3 5.x (checked
  with 5.4.1) silently keeps its own built-in exp/sin/cos/tan/tanh instead of the declaration (``(> (tanh 1.0)
  0.9)`` is unsat), so ``unsat`` rests on z3's transcendental reasoning. Either way a ``sat`` on such a file is
  not trusted: the z3 runner reports it as UNKNOWN.
- cvc5: logic ALL with exp/sin/cos; no tanh, defined exactly through exp; negatives as ``(- 1.0)``.
"""
from __future__ import annotations

from dataclasses import dataclass

DIALECTS = ("dreal", "z3", "cvc5")


@dataclass(frozen=True)
class Dialect:
    name: str
    logic: str
    native: frozenset[str]          # functions printed as themselves
    defined: dict                   # function -> (macro name, define-fun text) printed exactly through others
    uninterpreted: frozenset[str]   # functions declared (declare-fun f (Real) Real): unsat stays sound
    set_precision: bool
    produce_models: bool


_CVC5_TANH = ("cvnl_tanh", "(define-fun cvnl_tanh ((z Real)) Real (- 1.0 (/ 2.0 (+ (exp (* 2.0 z)) 1.0))))")

DREAL = Dialect("dreal", "QF_NRA", frozenset({"tanh", "exp", "log", "sin", "cos", "tan", "sqrt", "abs"}), {},
                frozenset(), True, False)
Z3 = Dialect("z3", "ALL", frozenset({"abs"}), {}, frozenset({"tanh", "exp", "log", "sin", "cos", "tan", "sqrt"}),
             False, True)
CVC5 = Dialect("cvc5", "ALL", frozenset({"exp", "sin", "cos", "abs", "sqrt"}), {"tanh": _CVC5_TANH},
               frozenset({"log", "tan"}), False, True)

BY_NAME = {"dreal": DREAL, "z3": Z3, "cvc5": CVC5}


def dialect(name: str) -> Dialect:
    try:
        return BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown SMT-LIB dialect {name!r}; known: {', '.join(DIALECTS)}") from None
