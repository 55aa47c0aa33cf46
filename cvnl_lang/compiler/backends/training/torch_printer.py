"""IR expression -> torch source text, for the generated training scripts.

A small dispatch printer (one method per IR node, unknown nodes raise) that writes Python with
the fewest parentheses Python's precedence allows, so the generated dynamics read like the
model. Numbers are printed from their exact text (``1.25`` stays ``1.25``); text that is not a
plain decimal literal is re-printed from its exact Fraction value, so no user text ever reaches
the script unchecked.
"""
from __future__ import annotations

import keyword
import re
from fractions import Fraction

from cvnl_lang import functions
from cvnl_lang.compiler.ir import Bin, Call, Expr, Neg, Num, Pow, SubsystemIR, Var, expr_vars
from cvnl_lang.diagnostics import Diagnostic, ModelError

# Python precedence levels we need (higher binds tighter).
_ADD, _MUL, _UNARY, _POW, _ATOM = 1, 2, 3, 4, 5
_BIN_LEVEL = {"+": _ADD, "-": _ADD, "*": _MUL, "/": _MUL}
_TORCH_FUNCS = {f.name: f"torch.{f.torch}" for f in functions.TABLE}
# A call whose argument holds no state is a plain number: torch functions reject Python floats.
_MATH_FUNCS = {f.name: f.python for f in functions.TABLE}
_DECIMAL = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")
_INTEGER = re.compile(r"^[+-]?\d+$")
# Names the script itself uses; a state called like one of these gets a neutral local name.
_RESERVED = {"x", "torch", "np", "numpy", "math", "json", "os", "sys", "time", "argparse", "vector_field"}


def number_text(num: Num) -> str:
    """Python literal for an exact IR number (the user's decimal text when it is one)."""
    text = num.text.strip()
    if _DECIMAL.match(text):
        return text.lstrip("+")
    try:
        value = Fraction(text)
    except (ValueError, ZeroDivisionError):
        raise ModelError([Diagnostic("E309", f"number {text!r} cannot be written into a training script")])
    if value.denominator == 1:
        return str(value.numerator)
    return f"{value.numerator}/{value.denominator}"


def _number_level(text: str) -> int:
    if text.startswith("-"):
        return _UNARY
    if "/" in text:
        return _MUL
    return _ATOM


def local_names(sub: SubsystemIR) -> dict[str, str]:
    """state name -> Python local name in the script (the state name itself when that is safe)."""
    out: dict[str, str] = {}
    for i, st in enumerate(sub.states):
        name = st.name
        ok = name.isascii() and name.isidentifier() and not keyword.iskeyword(name) and name not in _RESERVED \
            and not name.startswith("_")
        out[st.name] = name if ok else f"state_{i}"
    return out


class TorchPrinter:
    """Prints the equations of one subsystem; ``Var``s of other subsystems are an error."""

    def __init__(self, sub: SubsystemIR):
        self.sub = sub
        self.names = local_names(sub)

    def print(self, e: Expr) -> str:
        return self._walk(e)[0]

    def _walk(self, e: Expr) -> tuple[str, int]:
        method = getattr(self, f"walk_{type(e).__name__.lower()}", None)
        if method is None:
            raise TypeError(f"torch printer: unknown IR node {e!r}")
        return method(e)

    def walk_num(self, e: Num) -> tuple[str, int]:
        text = number_text(e)
        return text, _number_level(text)

    def walk_var(self, e: Var) -> tuple[str, int]:
        if e.subsystem != self.sub.name or e.state not in self.names:
            raise ModelError([Diagnostic(
                "E212", f"equation of {self.sub.name} refers to {e.subsystem}.{e.state}, which is not one of its states",
                self.sub.span)])
        return self.names[e.state], _ATOM

    def walk_neg(self, e: Neg) -> tuple[str, int]:
        arg, lvl = self._walk(e.arg)
        return f"-{self._wrap(arg, lvl, _UNARY)}", _UNARY

    def walk_bin(self, e: Bin) -> tuple[str, int]:
        level = _BIN_LEVEL.get(e.op)
        if level is None:
            raise TypeError(f"torch printer: unknown operator {e.op!r}")
        left, ll = self._walk(e.left)
        right, rl = self._walk(e.right)
        # Left-associative: the right operand of - and / (and of any same-level op) needs parentheses.
        right_min = level + 1 if e.op in "-/" else level
        return f"{self._wrap(left, ll, level)} {e.op} {self._wrap(right, rl, right_min)}", level

    def walk_pow(self, e: Pow) -> tuple[str, int]:
        base, bl = self._walk(e.base)
        exp, el = self._walk(e.exponent)
        # `a**b` binds tighter than unary minus on its left: (-x)**2 needs parentheses; the
        # exponent is wrapped unless it is an atom, which keeps `x**2` and `x**(1/2)` readable.
        return f"{self._wrap(base, bl, _ATOM)}**{self._wrap(exp, el, _ATOM)}", _POW

    def walk_call(self, e: Call) -> tuple[str, int]:
        table = _TORCH_FUNCS if len(e.args) == 1 and expr_vars(e.args[0]) else _MATH_FUNCS
        fn = table.get(e.fn)
        if fn is None or len(e.args) != 1:
            raise ModelError([Diagnostic("E309", f"function {e.fn!r} cannot be written into a training script",
                                         self.sub.span)])
        return f"{fn}({self.print(e.args[0])})", _ATOM

    @staticmethod
    def _wrap(text: str, level: int, needed: int) -> str:
        return text if level >= needed else f"({text})"


def is_integer_literal(text: str) -> bool:
    return bool(_INTEGER.match(text))


class CouplingPrinter(TorchPrinter):
    """Prints one coupling term G_ij(x_i, x_j) for the coupling-aware training: the target's states
    as ``x[..., k]`` and the source's as ``s[..., k]``, so that x of shape (N, 1, n_i) and source
    samples s of shape (1, S, n_j) broadcast to the (N, S) values of every pair."""

    def __init__(self, target: SubsystemIR, source: SubsystemIR):
        super().__init__(target)
        self.target_index = {st: k for k, st in enumerate(target.state_names)}
        self.source, self.source_index = source, {st: k for k, st in enumerate(source.state_names)}

    def walk_var(self, e: Var) -> tuple[str, int]:
        if e.subsystem == self.sub.name and e.state in self.target_index:
            return f"x[..., {self.target_index[e.state]}]", _ATOM
        if e.subsystem == self.source.name and e.state in self.source_index:
            return f"s[..., {self.source_index[e.state]}]", _ATOM
        raise ModelError([Diagnostic(
            "E212", f"a coupling into {self.sub.name} refers to {e.subsystem}.{e.state}, which is neither "
                    f"its own state nor one of {self.source.name}'s", self.sub.span)])
