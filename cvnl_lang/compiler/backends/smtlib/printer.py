"""sympy expression -> SMT-LIB term, with exact numerals and a fixed argument order (byte-identical output).

A dispatch on the node type that raises on anything it does not know (never a silent approximation). Neural
candidates appear as ``V_S(x...)`` (an undefined function) and ``Derivative(V_S(x...), x_k)``; they print as calls
of the define-fun macros written by :mod:`neural` (``(V_S a b)``, ``(V_S.grad0 a b)``).
"""
from __future__ import annotations

import re
from fractions import Fraction

import sympy as sp
from sympy.core.function import AppliedUndef

from cvnl_lang import functions
from cvnl_lang.compiler.backends.smtlib.dialects import Dialect
from cvnl_lang.compiler.backends.smtlib.numerals import real_literal

_SIMPLE = re.compile(r"^[A-Za-z~!$%^&*_+=<>?/\-][A-Za-z0-9~!$%^&*_+=<>.?/\-]*$")
_FUNC_NAMES = functions.sympy_classes()
# Integer powers up to this are written as products (every dialect reads '*'; not every one reads '^').
MAX_EXPANDED_POWER = 64


class UnsupportedTerm(ValueError):
    pass


def symbol_name(name: str) -> str:
    """A valid SMT-LIB symbol for a state/macro name (quoted |...| when not a simple symbol)."""
    if _SIMPLE.match(name):
        return name
    if "|" in name or "\\" in name:
        raise UnsupportedTerm(f"name {name!r} cannot be written as an SMT-LIB symbol")
    return f"|{name}|"


def grad_macro(fn_name: str, k: int) -> str:
    return f"{fn_name}.grad{k}"


class Printer:
    def __init__(self, dialect: Dialect, functions: dict):
        self.dialect = dialect
        self.functions = functions  # name -> NeuralFunction
        self.used: set[str] = set()  # elementary functions used (tanh, exp, ...)

    def term(self, e) -> str:
        if isinstance(e, sp.Symbol):
            return symbol_name(e.name)
        if isinstance(e, sp.Rational):
            return real_literal(Fraction(int(e.p), int(e.q)))
        if isinstance(e, sp.Float):
            raise UnsupportedTerm(f"inexact float {e} in an obligation")  # builders keep exact Rationals
        if isinstance(e, sp.Add):
            args = sorted(e.args, key=sp.default_sort_key)
            return "(+ " + " ".join(self.term(a) for a in args) + ")"
        if isinstance(e, sp.Mul):
            return self._mul(e)
        if isinstance(e, sp.Pow):
            return self._pow(e)
        if isinstance(e, sp.Derivative):
            return self._derivative(e)
        if isinstance(e, AppliedUndef):
            name = e.func.__name__
            if name not in self.functions:
                raise UnsupportedTerm(f"function {name} has no bound weights")
            return "(" + symbol_name(name) + " " + " ".join(self.term(a) for a in e.args) + ")"
        if isinstance(e, sp.Function) and e.func in _FUNC_NAMES:
            return self.call(_FUNC_NAMES[e.func], self.term(e.args[0]))
        raise UnsupportedTerm(f"cannot print {type(e).__name__}: {e}")

    def call(self, fn: str, arg: str) -> str:
        """An elementary function application in this dialect (native, defined macro or uninterpreted)."""
        d = self.dialect
        if fn not in d.native and fn not in d.defined and fn not in d.uninterpreted:
            raise UnsupportedTerm(f"{fn} is not available in the {d.name} dialect")
        self.used.add(fn)
        return f"({d.spelling(fn)} {arg})"

    def _mul(self, e: sp.Mul) -> str:
        coeff, rest = e.as_coeff_mul()
        num, den = [], []
        for f in sorted(rest, key=sp.default_sort_key):
            if isinstance(f, sp.Pow) and f.exp.is_Integer and f.exp < 0:
                den.append(self._pow(sp.Pow(f.base, -f.exp, evaluate=False)))
            else:
                num.append(self.term(f))
        c = Fraction(int(sp.Rational(coeff).p), int(sp.Rational(coeff).q))
        sign = c < 0
        c = abs(c)
        if c != 1 or not num:
            num.insert(0, real_literal(c))
        body = num[0] if len(num) == 1 else "(* " + " ".join(num) + ")"
        if den:
            body = f"(/ {body} {den[0] if len(den) == 1 else '(* ' + ' '.join(den) + ')'})"
        return f"(- {body})" if sign else body

    def _pow(self, e: sp.Pow) -> str:
        base, ex = e.base, e.exp
        if ex.is_Integer:
            n = int(ex)
            if n == 0:
                return "1.0"
            if abs(n) > MAX_EXPANDED_POWER:
                raise UnsupportedTerm(f"power {n} too large")
            b = self.term(base)
            prod = b if abs(n) == 1 else "(* " + " ".join([b] * abs(n)) + ")"
            return prod if n > 0 else f"(/ 1.0 {prod})"
        if ex == sp.Rational(1, 2):
            return self.call("sqrt", self.term(base))
        if ex == sp.Rational(-1, 2):
            return f"(/ 1.0 {self.call('sqrt', self.term(base))})"
        raise UnsupportedTerm(f"non-integer power {e}")

    def _derivative(self, e: sp.Derivative) -> str:
        f = e.expr
        if not isinstance(f, AppliedUndef) or f.func.__name__ not in self.functions:
            raise UnsupportedTerm(f"derivative of a non-neural expression {e}")
        if len(e.variable_count) != 1 or e.variable_count[0][1] != 1:
            raise UnsupportedTerm(f"only first derivatives of neural functions are supported: {e}")
        nf = self.functions[f.func.__name__]
        var = e.variable_count[0][0]
        k = list(nf.inputs).index(var)
        return "(" + symbol_name(grad_macro(nf.name, k)) + " " + " ".join(self.term(a) for a in f.args) + ")"
