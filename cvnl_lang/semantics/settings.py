"""Reading `{ key = value ... }` blocks against a schema: exact numbers stay text, integers
stay ints, names are checked against their choices, unknown keys are errors (E305)."""
from __future__ import annotations

from fractions import Fraction

from cvnl_lang.compiler import ir
from cvnl_lang.syntax import nodes
from cvnl_lang.syntax.unparse import expr as expr_text
from cvnl_lang.semantics.expressions import EvalError, Scope, _suggest, evaluate
from cvnl_lang.semantics.values import Const, ListVal, value_text


def entries(block: nodes.Settings, scope: Scope, allowed: dict[str, str] | None, where: str):
    """key -> entry (SettingValue or SettingBlock); duplicates and unknown keys reported."""
    out: dict[str, object] = {}
    for e in block.entries:
        key = e.key if isinstance(e, nodes.SettingValue) else _block_key(e)
        if key in out:
            scope.error("E102", f"`{key}` is set twice in {where}", e.span)
            continue
        if allowed is not None and key not in allowed:
            scope.error("E305", f"unknown setting `{key}` in {where}", e.span,
                        hint=_suggest(key, allowed) or f"known settings: {', '.join(sorted(allowed))}")
            continue
        if allowed is not None:
            want_block = allowed[key] == "block"
            if want_block != isinstance(e, nodes.SettingBlock):
                form = f"`{key} {{ ... }}`" if want_block else f"`{key} = ...`"
                scope.error("E305", f"`{key}` in {where} is written {form}", e.span)
                continue
        out[key] = e
    return out


def _block_key(e: nodes.SettingBlock) -> str:
    if e.key.indices:
        return e.key.name + "".join(f"[{expr_text(i)}]" for i in e.key.indices)
    return e.key.name


def number(e: nodes.SettingValue, scope: Scope, *, positive=False, nonneg=False) -> str:
    v = evaluate(e.value, scope) if not isinstance(e.value, nodes.String) else None
    if not isinstance(v, Const) or v.value is None:
        raise scope.error("E305", f"`{e.key}` must be an exact number", e.value.span)
    if positive and v.value <= 0:
        raise scope.error("E305", f"`{e.key}` must be positive", e.value.span)
    if nonneg and v.value < 0:
        raise scope.error("E305", f"`{e.key}` must not be negative", e.value.span)
    return value_text(v)


def integer(e: nodes.SettingValue, scope: Scope, *, minimum: int | None = None) -> int:
    v = evaluate(e.value, scope) if not isinstance(e.value, nodes.String) else None
    if not isinstance(v, Const) or v.value is None or v.value.denominator != 1:
        raise scope.error("E305", f"`{e.key}` must be an integer", e.value.span)
    n = v.value.numerator
    if minimum is not None and n < minimum:
        raise scope.error("E305", f"`{e.key}` must be at least {minimum}", e.value.span)
    if n.bit_length() > 62:
        raise scope.error("E305", f"`{e.key}` is too large", e.value.span)
    return n


def name(e: nodes.SettingValue, scope: Scope, choices: tuple[str, ...]) -> str:
    if not isinstance(e.value, nodes.Name) or e.value.id not in choices:
        raise scope.error("E305", f"`{e.key}` must be one of: {', '.join(choices)}", e.value.span,
                          hint=_suggest(e.value.id, choices) if isinstance(e.value, nodes.Name) else None)
    return e.value.id


def string(e: nodes.SettingValue, scope: Scope) -> str:
    if not isinstance(e.value, nodes.String):
        raise scope.error("E305", f"`{e.key}` must be a string in double quotes", e.value.span)
    return e.value.text


def int_list(e: nodes.SettingValue, scope: Scope, *, minimum: int = 1) -> list[int]:
    if not isinstance(e.value, nodes.ListLiteral) or not e.value.items:
        raise scope.error("E305", f"`{e.key}` must be a non-empty list of integers", e.value.span)
    out = []
    for it in e.value.items:
        v = evaluate(it, scope)
        if not isinstance(v, Const) or v.value is None or v.value.denominator != 1 or v.value < minimum:
            raise scope.error("E305", f"`{e.key}` must list integers >= {minimum}", it.span)
        if v.value > 100_000:
            raise scope.error("E305", f"`{e.key}` entry is too large", it.span)
        out.append(int(v.value))
    return out


def generic(e, scope: Scope):
    """A value without a schema (solver options, SOS options): int, exact text, name, string, list."""
    if isinstance(e, nodes.SettingBlock):
        return {k: generic(v, scope) for k, v in entries(e.block, scope, None, _block_key(e)).items()}
    return generic_value(e.value, scope)


def generic_value(v, scope: Scope):
    if isinstance(v, nodes.String):
        return v.text
    if isinstance(v, nodes.Name) and v.id not in scope.values:
        return v.id
    if isinstance(v, nodes.ListLiteral):
        return [generic_value(x, scope) for x in v.items]
    val = evaluate(v, scope)
    if isinstance(val, Const) and val.value is not None:
        if isinstance(val.expr, ir.Num) and _is_int_text(val.expr.text):
            return int(val.value)
        return value_text(val)
    if isinstance(val, ListVal):
        return [_list_json(x) for x in val.items]
    raise scope.error("E305", "a setting must be a number, a name, a string or a list", getattr(v, "span", None))


def _list_json(v):
    if isinstance(v, ListVal):
        return [_list_json(x) for x in v.items]
    return value_text(v)


def _is_int_text(t: str) -> bool:
    return t.lstrip("-").isdigit()


def matrix(e: nodes.SettingValue, scope: Scope) -> list[list[Fraction]] | None:
    v = evaluate(e.value, scope)
    if not isinstance(v, ListVal) or not v.items or not all(isinstance(r, ListVal) for r in v.items):
        raise scope.error("E305", f"`{e.key}` must be `identity` or a matrix [[...], ...]", e.value.span)
    rows = []
    for r in v.items:
        row = []
        for c in r.items:
            if not isinstance(c, Const) or c.value is None:
                raise scope.error("E305", f"`{e.key}` entries must be exact numbers", e.value.span)
            row.append(c)
        rows.append(row)
    return rows


__all__ = ["EvalError", "entries", "number", "integer", "name", "string", "int_list", "generic", "matrix"]
