"""The syntax tree of a `.net` file: frozen dataclasses, one per grammar rule.

Every node carries a ``span``; spans are excluded from equality (``compare=False``) so that
``parse(fmt(f)) == parse(f)`` compares structure, not layout. Parentheses are not nodes: the
tree shape is the grouping, and the formatter re-inserts the parentheses it needs.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Union

from cvnl_lang.diagnostics import Span


def _span() -> Span | None:
    return field(default=None, compare=False, repr=False)


# ---------------------------------------------------------------- expressions
@dataclass(frozen=True)
class Number:
    text: str  # exactly as written: "0.04", "1e-3"
    span: Span | None = _span()


@dataclass(frozen=True)
class Name:
    id: str
    span: Span | None = _span()


@dataclass(frozen=True)
class String:
    text: str  # without the quotes; only allowed as a setting value
    span: Span | None = _span()


@dataclass(frozen=True)
class Index:
    base: "Expr"
    index: "Expr"
    span: Span | None = _span()


@dataclass(frozen=True)
class Member:
    base: "Expr"
    name: str
    span: Span | None = _span()


@dataclass(frozen=True)
class Call:
    fn: str
    args: tuple["Expr", ...]
    span: Span | None = _span()


@dataclass(frozen=True)
class SumOver:
    """``sum(k in lo..hi: body)``, expanded at lowering into ``body[k=lo] + ... + body[k=hi]``."""
    var: str
    lo: "Expr"
    hi: "Expr"
    body: "Expr"
    span: Span | None = _span()


@dataclass(frozen=True)
class ListLiteral:
    items: tuple["Expr", ...]
    span: Span | None = _span()


@dataclass(frozen=True)
class Neg:
    arg: "Expr"
    span: Span | None = _span()


@dataclass(frozen=True)
class Binary:
    op: str  # + - * /
    left: "Expr"
    right: "Expr"
    span: Span | None = _span()


@dataclass(frozen=True)
class Power:
    base: "Expr"
    exponent: "Expr"
    span: Span | None = _span()


Expr = Union[Number, Name, Index, Member, Call, SumOver, ListLiteral, Neg, Binary, Power]

# `a + b - c` and `a * b / c` parse left-associatively into a left-deep spine of Binary nodes: a
# flat chain, not nesting. Passes that walk expressions iterate over a chain rather than recurse
# along it, so a chain's length does not count as depth.
_OP_GROUP = {"+": "sum", "-": "sum", "*": "product", "/": "product"}

# Semantics lowers a chain of up to this many operands as written (left-deep) and a longer one as
# a balanced tree, so the depth it adds to the lowered expression grows only logarithmically.
CHAIN_AS_WRITTEN = 32


def op_group(op: str) -> str:
    return _OP_GROUP[op]


def chain(e: Binary) -> tuple[Expr, list[Binary]]:
    """``t0 o1 t1 o2 t2 ...`` -> (t0, [the Binary nodes of o1, o2, ...] in source order).

    Each node's ``op`` and ``right`` are the next operator and operand; its ``span`` runs from
    t0 to that operand. Only operators of e's precedence group belong to the chain."""
    group = _OP_GROUP[e.op]
    links: list[Binary] = []
    node: Expr = e
    while isinstance(node, Binary) and _OP_GROUP[node.op] == group:
        links.append(node)
        node = node.left
    links.reverse()
    return node, links


@lru_cache(maxsize=1024)
def lowered_chain_depth(operands: int) -> int:
    """How many levels a chain of this many operands occupies once lowered: as written, or split
    in the middle (a sum; a long product's balanced numerator and denominator stay within this)."""
    if operands <= CHAIN_AS_WRITTEN:
        return operands - 1
    half = operands // 2
    return 1 + max(lowered_chain_depth(half), lowered_chain_depth(operands - half))


@dataclass(frozen=True)
class LValue:
    """A declared name, possibly indexed: ``x``, ``x[k]``, ``S[i][j]``."""
    name: str
    indices: tuple[Expr, ...] = ()
    span: Span | None = _span()


# ---------------------------------------------------------------- body statements
@dataclass(frozen=True)
class StateDecl:
    target: LValue
    lo: Expr
    hi: Expr
    span: Span | None = _span()


@dataclass(frozen=True)
class Der:
    target: LValue
    op: str  # "=" in a subsystem, "+=" in a coupling
    expr: Expr
    span: Span | None = _span()


@dataclass(frozen=True)
class Param:
    name: str
    value: Expr
    span: Span | None = _span()


@dataclass(frozen=True)
class RangeSource:
    lo: Expr
    hi: Expr
    span: Span | None = _span()


@dataclass(frozen=True)
class ListSource:
    """A list parameter, or ``nonzeros(M)`` (a call): iterate over its items."""
    expr: Expr
    span: Span | None = _span()


@dataclass(frozen=True)
class For:
    vars: tuple[str, ...]
    source: Union[RangeSource, ListSource]
    body: tuple["Stmt", ...]
    span: Span | None = _span()


# ---------------------------------------------------------------- network statements
@dataclass(frozen=True)
class Arg:
    name: str | None  # None for a positional argument
    value: Expr
    span: Span | None = _span()


@dataclass(frozen=True)
class SubsystemInst:
    target: LValue
    template: str
    args: tuple[Arg, ...]
    span: Span | None = _span()


@dataclass(frozen=True)
class SubsystemInline:
    target: LValue
    body: tuple["Stmt", ...]
    span: Span | None = _span()


@dataclass(frozen=True)
class CouplingInst:
    target: LValue
    source: LValue
    template: str
    args: tuple[Arg, ...]
    span: Span | None = _span()


@dataclass(frozen=True)
class CouplingInline:
    target: LValue
    source: LValue
    body: tuple[Der, ...]
    span: Span | None = _span()


@dataclass(frozen=True)
class SettingValue:
    key: str
    value: Union[Expr, String]
    span: Span | None = _span()


@dataclass(frozen=True)
class SettingBlock:
    key: LValue
    block: "Settings"
    span: Span | None = _span()


@dataclass(frozen=True)
class Settings:
    entries: tuple[Union[SettingValue, SettingBlock], ...]
    span: Span | None = _span()


@dataclass(frozen=True)
class Lyapunov:
    kind: str
    targets: tuple[LValue, ...]  # empty: every subsystem
    settings: Settings
    span: Span | None = _span()


@dataclass(frozen=True)
class Verify:
    settings: Settings
    span: Span | None = _span()


Stmt = Union[StateDecl, Der, Param, For, SubsystemInst, SubsystemInline, CouplingInst, CouplingInline,
             Lyapunov, Verify]


# ---------------------------------------------------------------- top level
@dataclass(frozen=True)
class ParamDecl:
    name: str
    default: Expr | None = None
    is_state: bool = False  # `state x`: a coupling template's state-name parameter
    span: Span | None = _span()


@dataclass(frozen=True)
class Template:
    name: str
    params: tuple[ParamDecl, ...]
    body: tuple[Stmt, ...]
    is_coupling: bool = False
    span: Span | None = _span()


@dataclass(frozen=True)
class Import:
    module: str | None = None  # `import oscillators` (stdlib)
    path: str | None = None    # `import "lib/my.net"` (relative to the importing file)
    span: Span | None = _span()


@dataclass(frozen=True)
class Network:
    name: str
    body: tuple[Stmt, ...]
    span: Span | None = _span()


@dataclass(frozen=True)
class Comment:
    text: str  # including the leading '#'
    line: int
    col: int


@dataclass(frozen=True)
class Module:
    items: tuple[Union[Import, Template, Network], ...]
    path: str = field(default="<string>", compare=False)
    comments: tuple[Comment, ...] = field(default=(), compare=False, repr=False)
    blank_lines: frozenset[int] = field(default=frozenset(), compare=False, repr=False)  # for the formatter
