"""Syntax-tree expressions -> compile-time values or IR expressions, in a scope.

Parameters are substituted here (``mu`` becomes ``Num("1.25")``), indexed names are resolved
(``S[1].x2`` -> ``Var("S1", "x2")``, ``x[k]`` -> the state ``xk``) and every reference is
checked; an error is reported to the bag and aborts only the current statement (EvalError).
"""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from fractions import Fraction

from cvnl_lang.compiler import ir
from cvnl_lang.diagnostics import DiagnosticBag, Instance, Span, did_you_mean
from cvnl_lang.syntax import nodes
from cvnl_lang.syntax.parser import MAX_NAME_LENGTH
from cvnl_lang.semantics.values import (MAX_EXPONENT, Const, ListVal, Sym, Value, approx, approx_apply,
                                        const_problem, exact_call, exact_pow, literal_problem, literal_value,
                                        negate_num_text, value_text)

MAX_SUM_TERMS = 10_000
# Loops and sums nest, so their sizes multiply: each one's own limit (MAX_SUM_TERMS,
# binding.MAX_LOOP_ITERATIONS) does not bound the work. The shipped models expand fewer than 100
# loop iterations and sum terms; a generated network of 10,000 subsystems about 40,000.
MAX_EXPANSIONS = 250_000
BUILTIN_CONST_FUNCS = ("len",)


class EvalError(Exception):
    """The current statement has an error (already reported); skip the rest of it."""


@dataclass
class Expansions:
    """Loop iterations and sum terms expanded so far in one model, shared by all its scopes."""
    count: int = 0
    exceeded: bool = False

    def spend(self, n: int, span: Span | None, scope: "Scope") -> None:
        if self.exceeded:
            raise EvalError("expansion limit (reported once)")
        self.count += n
        if self.count > MAX_EXPANSIONS:
            self.exceeded = True
            raise scope.error("E215", f"the model expands more than {MAX_EXPANSIONS:,} loop iterations and sum "
                              "terms in all", span, hint="nested loops and sums multiply their sizes")


def indexed_name(base: str, indices: list[int]) -> str:
    """S[1] -> "S1", S[1][2] -> "S1_2": names safe for files and solvers."""
    if not indices:
        return base
    return base + str(indices[0]) + "".join(f"_{i}" for i in indices[1:])


@dataclass
class Scope:
    bag: DiagnosticBag
    values: dict[str, Value] = field(default_factory=dict)        # params and loop variables
    states: dict[str, str] | None = None                          # own states: name -> subsystem IR name
    subsystems: dict[str, tuple[str, ...]] | None = None          # network: IR name -> its state names
    coupling: tuple[str, str] | None = None                       # (target, source) IR names
    state_params: dict[str, tuple[str, Span | None]] = field(default_factory=dict)
    notes: tuple[str, ...] = ()                                   # "in instantiation of ..." context
    failed: frozenset[str] = frozenset()                          # params whose definition had an error
    expansions: Expansions = field(default_factory=Expansions)    # shared by every scope of a model
    instance: Instance | None = None                              # the loop or template expansion

    def child(self, **updates) -> "Scope":
        s = Scope(self.bag, dict(self.values), self.states, self.subsystems, self.coupling,
                  dict(self.state_params), self.notes, self.failed, self.expansions, self.instance)
        for k, v in updates.items():
            setattr(s, k, v)
        return s

    def named_instance(self, label: str) -> Instance:
        """The instance of a subsystem or coupling declared in this scope: its name says more than the
        loop variables that made it (``D3`` rather than ``i = 3``)."""
        return Instance(label, looped=self.instance is not None and self.instance.looped)

    def error(self, code: str, message: str, span: Span | None, hint: str | None = None,
              notes: tuple[str, ...] = ()) -> EvalError:
        self.bag.error(code, message, span, notes=tuple(notes) + self.notes, hint=hint, instance=self.instance)
        return EvalError(message)

    def visible_names(self) -> list[str]:
        names = list(self.values)
        if self.states:
            names += list(self.states)
        if self.subsystems:
            names += list(self.subsystems)
        return names


def _suggest(name: str, candidates) -> str | None:
    close = difflib.get_close_matches(name, list(candidates), n=1)
    return f"did you mean `{close[0]}`?" if close else None


def as_int(v: Value, span: Span | None, scope: Scope, what: str = "an index") -> int:
    if not isinstance(v, Const) or v.value is None or v.value.denominator != 1:
        raise scope.error("E209", f"{what} must be an integer constant", span)
    if abs(v.value.numerator) > 10**9:
        raise scope.error("E209", f"{what} is too large", span)
    return v.value.numerator


def _flatten(e) -> tuple[nodes.Name, list] | None:
    """Name[i][j]... -> (Name, [i, j]); None for anything else."""
    idx = []
    while isinstance(e, nodes.Index):
        idx.append(e.index)
        e = e.base
    if isinstance(e, nodes.Name):
        return e, list(reversed(idx))
    return None


def resolve_lvalue(lv: nodes.LValue, scope: Scope) -> str:
    """The IR name of a declared (or referenced) lvalue: x -> "x", S[i] -> "S3"."""
    idx = []
    for i in lv.indices:
        n = as_int(evaluate(i, scope), i.span, scope)
        if n < 0:
            raise scope.error("E209", "an index in a name must be a non-negative integer", i.span)
        idx.append(n)
    name = indexed_name(lv.name, idx)
    if len(name) > MAX_NAME_LENGTH:
        raise scope.error("E007", f"the name `{name[:MAX_NAME_LENGTH]}...` has {len(name):,} characters with its "
                          f"indices: names are limited to {MAX_NAME_LENGTH}", lv.span)
    return name


def require_const(v: Value, span: Span | None, scope: Scope, what: str) -> Const:
    if isinstance(v, Const):
        return v
    if isinstance(v, ListVal):
        raise scope.error("E209", f"{what} must be a number, not a list", span)
    raise scope.error("E209", f"{what} must be a constant (it mentions a state)", span)


def _scalar(v: Value, span: Span | None, scope: Scope) -> Const | Sym:
    if isinstance(v, ListVal):
        raise scope.error("E209", "a list cannot be used in arithmetic", span,
                          hint="index it, e.g. mu[i]")
    return v


def evaluate(e, scope: Scope) -> Value:
    if isinstance(e, nodes.Number):
        problem = literal_problem(e.text)
        if problem is not None:
            raise scope.error("E214", problem, e.span)
        return Const(ir.Num(e.text), literal_value(e.text))
    if isinstance(e, nodes.Name):
        return _name(e, scope)
    if isinstance(e, nodes.Neg):
        a = _scalar(evaluate(e.arg, scope), e.arg.span, scope)
        if isinstance(a, Const):
            value = -a.value if a.value is not None else None
            approx_value = -a.approx if a.approx is not None else None
            if isinstance(a.expr, ir.Num):  # fold the sign into the literal: -0.04 stays exact text
                return Const(ir.Num(negate_num_text(a.expr.text)), value, approx_value)
            return Const(ir.Bin("*", ir.Num("-1"), a.expr), value, approx_value)
        # -e is lowered as (-1) * e: one shape for negation, the one sympy uses too
        return Sym(ir.Bin("*", ir.Num("-1"), a.expr))
    if isinstance(e, nodes.Binary):
        return _chain(e, scope)
    if isinstance(e, nodes.Power):
        return _power(e, scope)
    if isinstance(e, nodes.Call):
        return _call(e, scope)
    if isinstance(e, nodes.Index):
        return _index(e, scope)
    if isinstance(e, nodes.Member):
        return _member(e, scope)
    if isinstance(e, nodes.SumOver):
        return _sum(e, scope)
    if isinstance(e, nodes.ListLiteral):
        return _list(e, scope)
    if isinstance(e, nodes.String):
        raise scope.error("E209", "a string is not a value here", e.span)
    raise scope.error("E209", "unsupported expression", getattr(e, "span", None))


def _checked(c: Const, span: Span | None, scope: Scope) -> Const:
    problem = const_problem(c)
    if problem is None:
        return c
    if c.value is None and c.approx is not None and math.isnan(c.approx):  # undefined, not too large
        raise scope.error("E211", problem, span)
    raise scope.error("E214", problem, span)


def _chain(e: nodes.Binary, scope: Scope) -> Value:
    """`t0 o1 t1 o2 t2 ...` (one precedence level), evaluated without recursing along the chain.

    Up to nodes.CHAIN_AS_WRITTEN operands lower as written, left to right; a longer chain lowers to
    a balanced tree of the same value (and the same points where it is undefined), so the depth
    of the lowered expression, which every later pass walks recursively, grows only logarithmically."""
    first, links = nodes.chain(e)
    operands = [_scalar(evaluate(first, scope), first.span, scope)]
    for link in links:
        operands.append(_scalar(evaluate(link.right, scope), link.right.span, scope))
        if link.op == "/" and isinstance(operands[-1], Const) and operands[-1].value == 0:
            raise scope.error("E211", "division by zero", link.span)
    ops = [link.op for link in links]
    spans = [link.span for link in links]
    if nodes.op_group(e.op) == "sum":
        return _balanced(operands, ops, spans, scope)
    if len(operands) <= nodes.CHAIN_AS_WRITTEN:
        return _as_written(operands, ops, spans, scope)
    # a long product: t0 * (the factors after `*`) / (the factors after `/`), each a balanced tree
    numerator = [operands[0]] + [v for o, v in zip(ops, operands[1:]) if o == "*"]
    denominator = [v for o, v in zip(ops, operands[1:]) if o == "/"]
    num = _product(numerator, e.span, scope)
    return _combine("/", num, _product(denominator, e.span, scope), e.span, scope) if denominator else num


def _product(factors: list, span: Span | None, scope: Scope) -> Value:
    if len(factors) == 1:
        return factors[0]
    m = len(factors) // 2
    return _combine("*", _product(factors[:m], span, scope), _product(factors[m:], span, scope), span, scope)


def _as_written(operands: list, ops: list[str], spans: list, scope: Scope) -> Value:
    total = operands[0]
    for op, v, span in zip(ops, operands[1:], spans):
        total = _combine(op, total, v, span, scope)
    return total


_FLIP = {"+": "-", "-": "+"}


def _balanced(operands: list, ops: list[str], spans: list, scope: Scope) -> Value:
    """t0 o1 t1 ... with o in {+, -}: as written when short, else split in the middle into
    L o_m (t_m o' ...), the operators after a `-` flipped so the value is the same."""
    if len(operands) <= nodes.CHAIN_AS_WRITTEN:
        return _as_written(operands, ops, spans, scope)
    m = len(operands) // 2
    left = _balanced(operands[:m], ops[:m - 1], spans[:m - 1], scope)
    split = ops[m - 1]
    rest = ops[m:] if split != "-" else [_FLIP[o] for o in ops[m:]]
    right = _balanced(operands[m:], rest, spans[m:], scope)
    return _combine(split, left, right, spans[m - 1], scope)


def _combine(op: str, a: Const | Sym, b: Const | Sym, span: Span | None, scope: Scope) -> Value:
    tree = ir.Bin(op, a.expr, b.expr)
    if isinstance(a, Const) and isinstance(b, Const):
        value = _const_bin(op, a.value, b.value, span, scope)
        return _checked(Const(tree, value, approx_apply(op, approx(a), approx(b)) if value is None else None),
                        span, scope)
    return Sym(tree)


def _const_bin(op: str, a: Fraction | None, b: Fraction | None, span: Span | None,
               scope: Scope) -> Fraction | None:
    if a is None or b is None:
        return None
    if op == "/" and b == 0:
        raise scope.error("E211", "division by zero", span)
    big = max(a.numerator.bit_length(), a.denominator.bit_length(), b.numerator.bit_length(),
              b.denominator.bit_length())
    if big > 4096:
        return None
    return {"+": a + b, "-": a - b, "*": a * b}.get(op) if op != "/" else a / b


def _power(e: nodes.Power, scope: Scope) -> Value:
    a = _scalar(evaluate(e.base, scope), e.base.span, scope)
    b = _scalar(evaluate(e.exponent, scope), e.exponent.span, scope)
    if isinstance(b, Const):
        size = abs(b.value) if b.value is not None else (abs(b.approx) if b.approx is not None else None)
        if size is not None and not size <= MAX_EXPONENT:
            shown = value_text(b) if b.value is not None and len(value_text(b)) <= 40 else "this"
            raise scope.error("E214", f"exponent {shown} is too large: a constant exponent is at most "
                              f"{MAX_EXPONENT} in magnitude", e.exponent.span,
                              hint="a power x^n is expanded into n factors by the verifier")
    tree = ir.Pow(a.expr, b.expr)
    if isinstance(a, Const) and isinstance(b, Const):
        val = None
        if a.value is not None and b.value is not None:
            try:
                val = exact_pow(a.value, b.value)
            except ZeroDivisionError:
                raise scope.error("E211", "0 raised to a negative power", e.span) from None
        return _checked(Const(tree, val, approx_apply("^", approx(a), approx(b)) if val is None else None),
                        e.span, scope)
    return Sym(tree)


def _list(e: nodes.ListLiteral, scope: Scope) -> ListVal:
    items = []
    for it in e.items:
        v = evaluate(it, scope)
        if isinstance(v, Sym):
            raise scope.error("E209", "list items must be constants", it.span)
        items.append(v)
    shapes = [_shape(v) for v in items]
    if any(sh is not None for sh in shapes):
        # a list of lists is a matrix (or a list of tuples): every row the same length
        for k, (it, sh) in enumerate(zip(e.items, shapes)):
            if sh != shapes[0]:
                raise scope.error("E209", f"ragged matrix: row {k + 1} is {_shape_text(sh)}, "
                                  f"row 1 is {_shape_text(shapes[0])}", it.span,
                                  hint="every row of a list of lists must have the same length")
    return ListVal(tuple(items))


def _shape(v: Value) -> tuple[int, ...] | None:
    """(rows, columns, ...) of a list (lists inside are rectangular: checked when they were
    made); None for a number."""
    dims = []
    while isinstance(v, ListVal):
        dims.append(len(v.items))
        if not v.items:
            break
        v = v.items[0]
    return tuple(dims) if dims else None


def _shape_text(shape: tuple[int, ...] | None) -> str:
    if shape is None:
        return "a number"
    if len(shape) == 1:
        return f"a list of {shape[0]}"
    return "a " + "x".join(str(d) for d in shape) + " list"


def define_param(p: nodes.Param, scope: Scope) -> None:
    """`param name = value`; a definition with an error leaves the name failed, so that its uses
    are skipped quietly instead of each reporting an unknown name."""
    if p.name in scope.values:
        raise scope.error("E102", f"`{p.name}` is already defined", p.span)
    try:
        scope.values[p.name] = evaluate(p.value, scope)
    except EvalError:
        scope.failed = scope.failed | {p.name}
        raise


def _name(e: nodes.Name, scope: Scope) -> Value:
    if e.id in scope.values:
        return scope.values[e.id]
    if e.id in scope.failed:
        raise EvalError(f"`{e.id}` failed to evaluate (reported at its definition)")
    if scope.states is not None and e.id in scope.states:
        return Sym(ir.Var(scope.states[e.id], e.id))
    if scope.subsystems is not None and (e.id in scope.subsystems or e.id in ("target", "source")):
        raise scope.error("E209", f"`{e.id}` is a subsystem; name one of its states, e.g. {e.id}.x1", e.span)
    hint = _suggest(e.id, scope.visible_names())
    if scope.coupling is not None and hint is None:
        hint = "states in a coupling are qualified: target.x1, source.x2 or S[1].x1"
    raise scope.error("E101", f"unknown name `{e.id}`", e.span, hint=hint)


def _call(e: nodes.Call, scope: Scope) -> Value:
    if e.fn == "len":
        if len(e.args) != 1:
            raise scope.error("E107", "len() takes one argument", e.span)
        v = evaluate(e.args[0], scope)
        if not isinstance(v, ListVal):
            raise scope.error("E209", "len() needs a list", e.args[0].span)
        return Const(ir.Num(str(len(v.items))), Fraction(len(v.items)))
    if e.fn == "nonzeros":
        raise scope.error("E209", "nonzeros(...) can only be iterated over in a for loop", e.span)
    if e.fn not in ir.FUNCTIONS:
        raise scope.error("E106", f"unknown function `{e.fn}`", e.span,
                          hint=_suggest(e.fn, ir.FUNCTIONS) or f"functions: {', '.join(ir.FUNCTIONS)}")
    if len(e.args) != 1:
        raise scope.error("E107", f"{e.fn}() takes one argument, got {len(e.args)}", e.span)
    a = _scalar(evaluate(e.args[0], scope), e.args[0].span, scope)
    tree = ir.Call(e.fn, (a.expr,))
    if isinstance(a, Const):
        val = None
        if a.value is not None:
            try:
                val = exact_call(e.fn, a.value)
            except ZeroDivisionError as z:
                raise scope.error("E211", f"{e.fn}() is undefined here: {z}", e.span) from None
        return _checked(Const(tree, val, approx_apply(e.fn, approx(a)) if val is None else None), e.span, scope)
    return Sym(tree)


def _index(e: nodes.Index, scope: Scope) -> Value:
    flat = _flatten(e)
    if flat is not None and flat[0].id not in scope.values:
        # an indexed family name: a state x[k] of this subsystem, or a subsystem S[i] (needs `.state`)
        root, idx_exprs = flat
        name = resolve_lvalue(nodes.LValue(root.id, tuple(idx_exprs), root.span), scope)
        if scope.states is not None and name in scope.states:
            return Sym(ir.Var(scope.states[name], name))
        if scope.subsystems is not None and name in scope.subsystems:
            raise scope.error("E209", f"`{name}` is a subsystem; name one of its states, e.g. {name}.x1", e.span)
        raise scope.error("E101", f"unknown name `{name}`", e.span, hint=_suggest(name, scope.visible_names()))
    base = evaluate(e.base, scope)
    if not isinstance(base, ListVal):
        raise scope.error("E209", "only lists can be indexed", e.base.span)
    i = as_int(evaluate(e.index, scope), e.index.span, scope)
    if not 1 <= i <= len(base.items):
        raise scope.error("E208", f"index {i} is out of range 1..{len(base.items)}", e.index.span,
                          hint="indices start at 1")
    return base.items[i - 1]


def _subsystem_of(base, scope: Scope) -> str:
    flat = _flatten(base)
    if flat is None:
        raise scope.error("E209", "`.state` needs a subsystem on its left", base.span)
    root, idx = flat
    if scope.coupling is not None and not idx and root.id in ("target", "source"):
        return scope.coupling[0] if root.id == "target" else scope.coupling[1]
    name = resolve_lvalue(nodes.LValue(root.id, tuple(idx), root.span), scope)
    if scope.states is not None and scope.coupling is None:
        raise scope.error("E212", f"a subsystem's equations use only its own states, not states of `{name}`",
                          base.span, hint="put terms that involve another subsystem in a `coupling`")
    if scope.subsystems is None or name not in scope.subsystems:
        hint = did_you_mean(name, scope.subsystems or (), "subsystems")
        raise scope.error("E101", f"unknown subsystem `{name}`", base.span, hint=hint)
    return name


def _member(e: nodes.Member, scope: Scope) -> Value:
    sub = _subsystem_of(e.base, scope)
    state, span = e.name, e.span
    if e.name in scope.state_params:
        state, arg_span = scope.state_params[e.name]
        span = arg_span or e.span
    if scope.coupling is not None and sub not in scope.coupling:
        t, s = scope.coupling
        raise scope.error("E201", f"coupling {t} <- {s} references a third subsystem {sub}", e.span,
                          hint=f"a coupling term G_ij may only use states of {t} and {s}")
    states = scope.subsystems.get(sub, ()) if scope.subsystems else ()
    if state not in states:
        raise scope.error("E202", f"subsystem {sub} has no state `{state}`", span,
                          hint=did_you_mean(state, states, "its states"))
    return Sym(ir.Var(sub, state))


def _sum(e: nodes.SumOver, scope: Scope) -> Value:
    lo = as_int(evaluate(e.lo, scope), e.lo.span, scope, "a sum bound")
    hi = as_int(evaluate(e.hi, scope), e.hi.span, scope, "a sum bound")
    if hi - lo + 1 > MAX_SUM_TERMS:
        raise scope.error("E209", f"sum over more than {MAX_SUM_TERMS} terms", e.span)
    scope.expansions.spend(max(0, hi - lo + 1), e.span, scope)
    terms = []
    for k in range(lo, hi + 1):
        inner = scope.child()
        inner.values[e.var] = Const(ir.Num(str(k)), Fraction(k))
        terms.append(_scalar(evaluate(e.body, inner), e.body.span, scope))
    if not terms:
        return Const(ir.Num("0"), Fraction(0))
    total = _add_all(terms)
    return _checked(total, e.span, scope) if isinstance(total, Const) else total


def _add2(a, b):
    tree = ir.Bin("+", a.expr, b.expr)
    if isinstance(a, Const) and isinstance(b, Const):
        value = (a.value + b.value) if a.value is not None and b.value is not None else None
        return Const(tree, value, approx_apply("+", approx(a), approx(b)) if value is None else None)
    return Sym(tree)


def _add_all(terms: list):
    """t1 + t2 + ... left to right, as written; long sums as a balanced tree, so that the depth
    of the expression (which every later pass walks recursively) grows only logarithmically."""
    if len(terms) <= 32:
        total = terms[0]
        for t in terms[1:]:
            total = _add2(total, t)
        return total
    mid = len(terms) // 2
    return _add2(_add_all(terms[:mid]), _add_all(terms[mid:]))
