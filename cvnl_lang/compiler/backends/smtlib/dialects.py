"""What each target solver accepts (see the issue and the solvers' manuals).

- dreal: native transcendental functions (tanh, exp, sin ...), ``(set-logic QF_NRA)``, ``(set-option :precision
  0.0001)`` (decimal point required). Neurons are shared by define-fun macros *with arguments* only: dReal turns a
  0-ary define-fun or a let into a delta-relaxed equality, which would weaken the formula.
- z3: logic ALL; no exponent literals. Standard SMT-LIB has no tanh/exp/sin, so the file declares them
  (``(declare-fun tanh (Real) Real)``) and lists them in the header (``; uninterpreted: tanh``). An older z3 then
  treats them as uninterpreted, which keeps ``unsat`` sound (it holds for every interpretation); z3 5.x (checked
  with 5.4.1; atan with 5.5.0) silently keeps its own built-in exp/sin/cos/tan/tanh/atan instead of the
  declaration (``(> (tanh 1.0) 0.9)`` is unsat), so ``unsat`` rests on z3's transcendental reasoning. Either way a ``sat`` on such a file is
  not trusted: the z3 runner reports it as UNKNOWN.
- cvc5: logic ALL with exp/sin/cos/arctan; no tanh, defined exactly through exp; negatives as ``(- 1.0)``.

Which function is native, defined or uninterpreted in which dialect (and why) is the ``smt`` column of the
function table, ``cvnl_lang/functions.py``.
"""
from __future__ import annotations

from dataclasses import dataclass

from cvnl_lang import functions

DIALECTS = functions.SMT_DIALECTS


@dataclass(frozen=True)
class Dialect:
    name: str
    logic: str
    native: dict[str, str]          # function -> the dialect's symbol for it (atan -> arctan)
    defined: dict                   # function -> (macro name, define-fun text) printed exactly through others
    uninterpreted: frozenset[str]   # functions declared (declare-fun f (Real) Real): unsat stays sound
    set_precision: bool
    produce_models: bool

    def spelling(self, fn: str) -> str:
        """The symbol an application of ``fn`` is printed with (native, macro or declared name)."""
        if fn in self.native:
            return self.native[fn]
        if fn in self.defined:
            return self.defined[fn][0]
        return fn


def _from_table(name: str, logic: str, set_precision: bool, produce_models: bool) -> Dialect:
    """A dialect's function rules, read from the table's ``smt`` column."""
    native, defined, uninterpreted = {}, {}, set()
    for f in functions.TABLE:
        v = f.smt[name]
        if isinstance(v, str):
            native[f.name] = v
        elif isinstance(v, functions.Defined):
            defined[f.name] = (v.macro, v.text)
        else:
            uninterpreted.add(f.name)
    return Dialect(name, logic, native, defined, frozenset(uninterpreted), set_precision, produce_models)


DREAL = _from_table("dreal", "QF_NRA", True, False)
Z3 = _from_table("z3", "ALL", False, True)
CVC5 = _from_table("cvc5", "ALL", False, True)

BY_NAME = {"dreal": DREAL, "z3": Z3, "cvc5": CVC5}


def dialect(name: str) -> Dialect:
    try:
        return BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown SMT-LIB dialect {name!r}; known: {', '.join(DIALECTS)}") from None


def uninterpreted_reason(dialect_name: str, fn: str) -> str:
    """Why ``fn`` is declared uninterpreted in a dialect (from the table)."""
    return functions.get(fn).smt_reason[dialect_name]
