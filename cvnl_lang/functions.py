"""The elementary functions of the language: one row per function, read by every layer.

The front end imports this module and must stay free of sympy, torch, flint and casadi, so a row
holds only names and plain data (stdlib ``math`` floats). Each consumer builds its own dict from the
rows when it is imported: the symbolic layer ``getattr(sympy, row.sympy)``, the SMT-LIB dialects
``row.smt[dialect]``, the torch evaluators ``getattr(torch, row.torch)``, and so on. A function is
added by adding its row; a backend needs its own code for it only when the row's generic rules
(below) do not fit, and ``tests/test_functions_table.py`` checks that every consumer has exactly
the table's names.

A row:

  name         as written in a model (``atan(x)``), in the IR, in ``Obligation.needs`` and as the op of
               the built-in verifier's program
  sympy        the sympy constructor's attribute name (``Abs`` for abs). ``sympy_class``: whether
               ``sympy.<sympy>(x)`` stays an application of that class; sqrt(x) becomes Pow(x, 1/2), so
               every sympy walker meets sqrt as a power, never as a function node
  derivative   d/dx as a builder ``derivative(sp, x)`` given the sympy module: the affine and arb
               evaluators enclose it over a box for their mean-value forms when they have no
               dedicated rule, and the table's test compares it with sympy's own differentiation.
               Those forms need the function differentiable wherever it is defined: one that is not
               (abs, at 0) has dedicated rules
  smt          dialect -> the SMT-LIB symbol (``arctan``), a ``Defined`` macro written exactly through
               other functions, or None: the dialect has no such function, so the file declares it
               uninterpreted (``(declare-fun atan (Real) Real)``): unsat stays sound (it holds for every
               interpretation), sat is inconclusive. ``smt_reason`` says why for each None
  torch        attribute of ``torch`` (training scripts, float point evaluation)
  python       a float function's text in a script that imports ``math`` (``math.atan``, ``abs``):
               the training scripts' constant arguments and the front end's approximate constants
  casadi       attribute of ``casadi``
  arb          the python-flint ``arb`` method (``x.atan()``)
  monotone     Monotone(...) when the function is non-decreasing where defined: the interval
               evaluators then enclose it from the two ends of a box, rounded outward and clamped to
               its range (arb: from the two ends too). None: not monotone; the torch interval
               evaluator has a dedicated enclosure for it, arb encloses it on the whole ball
  transcendental  not algebraic (cvc5's complete polynomial procedure must not be used on it)
  at_zero      its exact value at 0 (the front end's exact origin checks); None where undefined
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping

SMT_DIALECTS = ("dreal", "z3", "cvc5")

# pi/2 lies strictly between math.pi / 2 and the next float up (math.pi is below pi by ~1.2e-16):
# the range bound that a float enclosure of atan may be clamped to.
HALF_PI_UP = math.nextafter(math.pi / 2, math.inf)


@dataclass(frozen=True)
class Monotone:
    """A non-decreasing function: f([lo, hi]) = [f(lo), f(hi)] where defined.

    range_lo/range_hi: floats bounding every value (an enclosure may be clamped to them);
    domain_lo: defined only for x >= domain_lo (x > domain_lo when ``strict``); None: everywhere."""
    range_lo: float | None = None
    range_hi: float | None = None
    domain_lo: float | None = None
    strict: bool = False


@dataclass(frozen=True)
class Defined:
    """A function an SMT-LIB dialect lacks but that is written exactly through functions it has."""
    macro: str
    text: str   # the define-fun command


@dataclass(frozen=True)
class Function:
    name: str
    sympy: str
    derivative: Callable
    smt: Mapping[str, str | Defined | None]
    smt_reason: Mapping[str, str]
    torch: str
    python: str
    casadi: str
    arb: str
    monotone: Monotone | None
    transcendental: bool
    at_zero: int | None
    sympy_class: bool = True

    def smt_name(self, dialect: str) -> str | None:
        """The SMT-LIB symbol of a function native to ``dialect``; None when it is defined or uninterpreted."""
        v = self.smt[dialect]
        return v if isinstance(v, str) else None


def _z3_reason(name: str) -> str:
    return (f"z3 reads standard SMT-LIB, which has no {name}: declared uninterpreted "
            "(unsat stays sound, sat is inconclusive)")


_CVC5_TANH = Defined("cvnl_tanh", "(define-fun cvnl_tanh ((z Real)) Real (- 1.0 (/ 2.0 (+ (exp (* 2.0 z)) 1.0))))")

TABLE: tuple[Function, ...] = (
    Function("sin", "sin", lambda sp, x: sp.cos(x),
             {"dreal": "sin", "z3": None, "cvc5": "sin"}, {"z3": _z3_reason("sin")},
             torch="sin", python="math.sin", casadi="sin", arb="sin",
             monotone=None, transcendental=True, at_zero=0),
    Function("cos", "cos", lambda sp, x: -sp.sin(x),
             {"dreal": "cos", "z3": None, "cvc5": "cos"}, {"z3": _z3_reason("cos")},
             torch="cos", python="math.cos", casadi="cos", arb="cos",
             monotone=None, transcendental=True, at_zero=1),
    Function("tan", "tan", lambda sp, x: 1 + sp.tan(x) ** 2,
             {"dreal": "tan", "z3": None, "cvc5": None},
             {"z3": _z3_reason("tan"),
              "cvc5": "the cvc5 dialect does not use cvc5's tan: declared uninterpreted "
                      "(unsat stays sound, sat is inconclusive)"},
             torch="tan", python="math.tan", casadi="tan", arb="tan",
             monotone=None, transcendental=True, at_zero=0),
    Function("exp", "exp", lambda sp, x: sp.exp(x),
             {"dreal": "exp", "z3": None, "cvc5": "exp"}, {"z3": _z3_reason("exp")},
             torch="exp", python="math.exp", casadi="exp", arb="exp",
             monotone=Monotone(range_lo=0.0), transcendental=True, at_zero=1),
    Function("log", "log", lambda sp, x: 1 / x,
             {"dreal": "log", "z3": None, "cvc5": None},
             {"z3": _z3_reason("log"),
              "cvc5": "cvc5 has no logarithm: declared uninterpreted (unsat stays sound, sat is inconclusive)"},
             torch="log", python="math.log", casadi="log", arb="log",
             monotone=Monotone(domain_lo=0.0, strict=True), transcendental=True, at_zero=None),
    Function("sqrt", "sqrt", lambda sp, x: 1 / (2 * sp.sqrt(x)),
             {"dreal": "sqrt", "z3": None, "cvc5": "sqrt"}, {"z3": _z3_reason("sqrt")},
             torch="sqrt", python="math.sqrt", casadi="sqrt", arb="sqrt",
             monotone=Monotone(range_lo=0.0, domain_lo=0.0), transcendental=False, at_zero=0,
             sympy_class=False),
    Function("tanh", "tanh", lambda sp, x: 1 - sp.tanh(x) ** 2,
             {"dreal": "tanh", "z3": None, "cvc5": _CVC5_TANH}, {"z3": _z3_reason("tanh")},
             torch="tanh", python="math.tanh", casadi="tanh", arb="tanh",
             monotone=Monotone(range_lo=-1.0, range_hi=1.0), transcendental=True, at_zero=0),
    Function("abs", "Abs", lambda sp, x: sp.sign(x),
             {"dreal": "abs", "z3": "abs", "cvc5": "abs"}, {},
             torch="abs", python="abs", casadi="fabs", arb="__abs__",
             monotone=None, transcendental=False, at_zero=0),
    Function("atan", "atan", lambda sp, x: 1 / (1 + x ** 2),
             {"dreal": "arctan", "z3": None, "cvc5": "arctan"}, {"z3": _z3_reason("atan")},
             torch="atan", python="math.atan", casadi="atan", arb="atan",
             monotone=Monotone(range_lo=-HALF_PI_UP, range_hi=HALF_PI_UP), transcendental=True, at_zero=0),
)

BY_NAME: dict[str, Function] = {f.name: f for f in TABLE}


def names() -> tuple[str, ...]:
    """The function names a model may call, in table order."""
    return tuple(f.name for f in TABLE)


def get(name: str) -> Function:
    return BY_NAME[name]


def python_function(name: str) -> Callable[[float], float]:
    """The float function of ``row.python`` (``math.atan``, or a builtin such as ``abs``)."""
    text = BY_NAME[name].python
    if text.startswith("math."):
        return getattr(math, text[len("math."):])
    import builtins
    return getattr(builtins, text)


def smt_spelling(name: str, dialect: str) -> str:
    """The symbol an application of ``name`` is printed with in an SMT-LIB dialect: its native
    symbol, its macro's name, or (declared uninterpreted) its own name."""
    v = get(name).smt[dialect]
    if isinstance(v, str):
        return v
    if isinstance(v, Defined):
        return v.macro
    return name


_BY_CLASS: dict | None = None


def needs_name(cls) -> str | None:
    """The table name of a sympy function class (``sympy.Abs`` -> "abs"), None for any other class
    (an undefined function such as a neural ``V_S1``, a sympy function outside the table, and also
    ``Pow``: sqrt appears in sympy as a power with exponent 1/2)."""
    global _BY_CLASS
    if _BY_CLASS is None:
        import sympy
        _BY_CLASS = {getattr(sympy, f.sympy): f.name for f in TABLE if f.sympy_class}
    try:
        return _BY_CLASS.get(cls)
    except TypeError:   # not hashable: not a class of the table
        return None


def sympy_functions() -> dict:
    """name -> the sympy constructor (sqrt included: it builds a Pow)."""
    import sympy
    return {f.name: getattr(sympy, f.sympy) for f in TABLE}


def sympy_classes() -> dict:
    """sympy function class -> name, for the rows that sympy keeps as function applications."""
    import sympy
    return {getattr(sympy, f.sympy): f.name for f in TABLE if f.sympy_class}


def _check_table() -> None:
    for f in TABLE:
        missing = [d for d in SMT_DIALECTS if d not in f.smt]
        if missing:
            raise AssertionError(f"{f.name}: no SMT-LIB entry for {missing}")
        unexplained = [d for d in SMT_DIALECTS if f.smt[d] is None and not f.smt_reason.get(d)]
        if unexplained:
            raise AssertionError(f"{f.name}: uninterpreted in {unexplained} without a reason")
    if len(BY_NAME) != len(TABLE):
        raise AssertionError("duplicate function names in the table")


_check_table()

__all__ = ["TABLE", "BY_NAME", "Function", "Monotone", "Defined", "SMT_DIALECTS", "HALF_PI_UP", "names", "get",
           "python_function", "needs_name", "sympy_functions", "sympy_classes"]
