"""What each target solver accepts (see the issue and the solvers' manuals).

- dreal: native transcendental functions (tanh, exp, sin ...), ``(set-logic QF_NRA)``, ``(set-option :precision
  0.0001)`` (decimal point required). Neurons are shared by define-fun macros *with arguments* only: dReal turns a
  0-ary define-fun or a let into a delta-relaxed equality, which would weaken the formula.
- z3: logic ALL; no exponent literals. z3 has no tanh/exp/sin: such functions are declared uninterpreted, which
  keeps ``unsat`` sound (it holds for every interpretation) but makes ``sat`` inconclusive; the file header lists
  them (``; uninterpreted: tanh``) and the z3 runner downgrades such a ``sat`` to UNKNOWN.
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
