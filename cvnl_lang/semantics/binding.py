"""Loops and template arguments: what a `for` iterates over, and template parameters <- arguments."""
from __future__ import annotations

from fractions import Fraction

from cvnl_lang.compiler import ir
from cvnl_lang.diagnostics import Instance, Span
from cvnl_lang.syntax import nodes
from cvnl_lang.semantics.expressions import EvalError, Scope, _suggest, as_int, evaluate
from cvnl_lang.semantics.values import Const, ListVal, Sym, Value, ir_text, value_text

MAX_LOOP_ITERATIONS = 100_000


def note(span: Span | None, what: str) -> tuple[str, ...]:
    return (f"in {what} at {span}",) if span is not None else ()


def loop_bindings(f: nodes.For, scope: Scope) -> list[dict[str, Value]]:
    """One dict of loop-variable values per iteration."""
    def num(k: int) -> Const:
        return Const(ir.Num(str(k)), Fraction(k))

    src = f.source
    if isinstance(src, nodes.RangeSource):
        if len(f.vars) != 1:
            raise scope.error("E209", "a range gives one loop variable", src.span)
        lo = as_int(evaluate(src.lo, scope), src.lo.span, scope, "a range bound")
        hi = as_int(evaluate(src.hi, scope), src.hi.span, scope, "a range bound")
        if hi - lo + 1 > MAX_LOOP_ITERATIONS:
            raise scope.error("E209", f"loop over more than {MAX_LOOP_ITERATIONS} values", src.span)
        scope.expansions.spend(max(0, hi - lo + 1), src.span, scope)
        return [{f.vars[0]: num(k)} for k in range(lo, hi + 1)]
    e = src.expr
    if isinstance(e, nodes.Call) and e.fn == "nonzeros":
        if len(e.args) != 1:
            raise scope.error("E107", "nonzeros() takes one matrix", e.span)
        m = evaluate(e.args[0], scope)
        rows = _matrix(m, e.args[0].span, scope)
        if len(f.vars) not in (2, 3):
            raise scope.error("E209", "nonzeros(M) gives (i, j) or (i, j, value)", src.span)
        out = []
        for i, row in enumerate(rows, start=1):
            for j, c in enumerate(row, start=1):
                if c.value is None:
                    raise scope.error("E209", f"entry [{i}][{j}] is not an exact number", e.args[0].span)
                if c.value != 0:
                    b = {f.vars[0]: num(i), f.vars[1]: num(j)}
                    if len(f.vars) == 3:
                        b[f.vars[2]] = c
                    out.append(b)
        scope.expansions.spend(len(out), src.span, scope)
        return out
    v = evaluate(e, scope)
    if not isinstance(v, ListVal):
        raise scope.error("E209", "a for loop runs over a range a..b, a list or nonzeros(M)", src.span)
    scope.expansions.spend(len(v.items), src.span, scope)
    out = []
    for item in v.items:
        if len(f.vars) == 1:
            out.append({f.vars[0]: item})
        elif isinstance(item, ListVal) and len(item.items) == len(f.vars):
            out.append(dict(zip(f.vars, item.items)))
        else:
            raise scope.error("E209", f"each item must be a list of {len(f.vars)} values", src.span)
    return out


def _matrix(v: Value, span, scope: Scope) -> list[list[Const]]:
    if not isinstance(v, ListVal) or not all(isinstance(r, ListVal) for r in v.items):
        raise scope.error("E209", "expected a matrix (a list of rows)", span)
    rows = []
    for r in v.items:
        if not all(isinstance(c, Const) for c in r.items):
            raise scope.error("E209", "matrix entries must be numbers", span)
        rows.append(list(r.items))
    return rows


def _binding_text(v: Value) -> str:
    if isinstance(v, Const):
        return value_text(v)
    if isinstance(v, ListVal):
        return "[" + ", ".join(_binding_text(x) for x in v.items) + "]"
    return ir_text(v.expr)


def binding_label(binding: dict[str, Value]) -> str:
    """``i = 3`` or ``(i, j) = (1, 2)``: one loop iteration, as a diagnostic's note names it."""
    names, values = list(binding), [_binding_text(v) for v in binding.values()]
    if len(names) == 1:
        return f"{names[0]} = {values[0]}"
    return f"({', '.join(names)}) = ({', '.join(values)})"


def bind_loop(scope: Scope, binding: dict[str, Value], span) -> Scope:
    """The scope of one loop iteration; a diagnostic in it carries the iteration as its instance, after
    the enclosing one (``D1, k = 2`` for a loop in the template of D1)."""
    label = binding_label(binding)
    outer = scope.instance
    inner = scope.child(instance=Instance(f"{outer.label}, {label}" if outer else label, looped=True))
    for k, v in binding.items():
        inner.values[k] = v
    return inner


def bind_arguments(tpl: nodes.Template, args: tuple[nodes.Arg, ...], caller: Scope, inner: Scope,
                   call_span: Span | None) -> dict[str, Value] | None:
    """Template parameters <- call arguments (positional, then named, then defaults)."""
    params = list(tpl.params)
    names = [p.name for p in params]
    given: dict[str, tuple[nodes.Arg, Value | str]] = {}
    ok = True
    positional_done = False
    for k, a in enumerate(args):
        if a.name is None:
            if positional_done:
                caller.error("E105", "a positional argument after a named one", a.span)
                ok = False
                continue
            if k >= len(params):
                caller.error("E105", f"{tpl.name} takes {len(params)} argument{'s' if len(params) != 1 else ''}, "
                             f"got {len(args)}", a.span, notes=(f"{tpl.name}({', '.join(names)})",))
                ok = False
                continue
            pname = params[k].name
        else:
            positional_done = True
            pname = a.name
            if pname not in names:
                caller.error("E105", f"{tpl.name} has no parameter `{pname}`", a.span,
                             hint=_suggest(pname, names) or f"parameters: {', '.join(names) or 'none'}")
                ok = False
                continue
        if pname in given:
            caller.error("E102", f"argument `{pname}` is given twice", a.span)
            ok = False
            continue
        decl = params[names.index(pname)]
        try:
            if decl.is_state:
                if not isinstance(a.value, nodes.Name):
                    raise caller.error("E209", f"`{pname}` expects a state name (e.g. x1)", a.value.span)
                given[pname] = (a, a.value.id)
            else:
                given[pname] = (a, evaluate(a.value, caller))
        except EvalError:
            ok = False
            given[pname] = (a, None)  # reported already; not "missing" too
    values: dict[str, Value] = {}
    for p in params:
        if p.name in given:
            a, v = given[p.name]
            if v is None:
                continue
            if p.is_state:
                inner.state_params[p.name] = (v, a.value.span)
            else:
                if isinstance(v, Sym):
                    caller.error("E209", f"argument `{p.name}` must be a constant", a.value.span)
                    ok = False
                    continue
                values[p.name] = v
                inner.values[p.name] = v
        elif p.default is not None:
            try:
                v = evaluate(p.default, inner)
                values[p.name] = v
                inner.values[p.name] = v
            except EvalError:
                ok = False
        else:
            caller.error("E105", f"missing argument `{p.name}` for {tpl.name}", call_span,
                         notes=(f"{tpl.name}({', '.join(names)})",))
            ok = False
    return values if ok else None
