"""The formatter: syntax tree -> canonical text (`cvnlc fmt`).

Canonical form: two-space indent, one statement per line, one blank line between top-level
items, blank lines inside blocks kept (at most one), minimal parentheses, `x^2` without spaces and
binary operators with spaces. Comments are not in the tree; they are re-inserted by source line:
a comment on its own line goes before the next statement, a comment after a statement stays at the
end of that statement's line. ``parse(format_module(m)) == m`` and formatting is idempotent.
"""
from __future__ import annotations

from cvnl_lang.syntax import nodes

INDENT = "  "
MAX_WIDTH = 100

_PREC = {"+": 1, "-": 1, "*": 2, "/": 2}
_NEG, _POW, _POSTFIX, _ATOM = 3, 4, 5, 6


def _prec(e) -> int:
    if isinstance(e, nodes.Binary):
        return _PREC[e.op]
    if isinstance(e, nodes.Neg):
        return _NEG
    if isinstance(e, nodes.Power):
        return _POW
    if isinstance(e, (nodes.Index, nodes.Member)):
        return _POSTFIX
    return _ATOM


def _wrap(e, min_prec: int) -> str:
    s = expr(e)
    return f"({s})" if _prec(e) < min_prec else s


def expr(e) -> str:
    if isinstance(e, nodes.Number):
        return e.text
    if isinstance(e, nodes.Name):
        return e.id
    if isinstance(e, nodes.String):
        return f'"{e.text}"'
    if isinstance(e, nodes.Binary):
        p = _PREC[e.op]
        # a flat chain is printed in one loop, not one recursion per operator; left-associative:
        # a right operand needs parentheses at equal precedence
        first, links = nodes.chain(e)
        return _wrap(first, p) + "".join(f" {link.op} {_wrap(link.right, p + 1)}" for link in links)
    if isinstance(e, nodes.Neg):
        return "-" + _wrap(e.arg, _NEG)
    if isinstance(e, nodes.Power):
        return f"{_wrap(e.base, _POSTFIX)}^{_wrap(e.exponent, _NEG)}"
    if isinstance(e, nodes.Index):
        return f"{_wrap(e.base, _POSTFIX)}[{expr(e.index)}]"
    if isinstance(e, nodes.Member):
        return f"{_wrap(e.base, _POSTFIX)}.{e.name}"
    if isinstance(e, nodes.Call):
        return f"{e.fn}({', '.join(expr(a) for a in e.args)})"
    if isinstance(e, nodes.SumOver):
        return f"sum({e.var} in {expr(e.lo)}..{expr(e.hi)}: {expr(e.body)})"
    if isinstance(e, nodes.ListLiteral):
        return "[" + ", ".join(expr(a) for a in e.items) + "]"
    raise TypeError(f"not an expression node: {e!r}")


def lvalue(lv: nodes.LValue) -> str:
    return lv.name + "".join(f"[{expr(i)}]" for i in lv.indices)


def _value_lines(prefix: str, value) -> list[str]:
    """`prefix + value`; a long list of lists (a matrix) is broken one row per line."""
    one = prefix + expr(value)
    if (len(one) <= MAX_WIDTH or not isinstance(value, nodes.ListLiteral) or len(value.items) < 2
            or not all(isinstance(r, nodes.ListLiteral) for r in value.items)):
        return [one]
    pad = " " * (len(prefix) + 1)
    cells = [[expr(c) for c in r.items] for r in value.items]
    if len({len(r) for r in cells}) == 1:  # a matrix: right-align its columns
        widths = [max(len(r[k]) for r in cells) for k in range(len(cells[0]))]
        rows = ["[" + ", ".join(c.rjust(w) for c, w in zip(r, widths)) + "]" for r in cells]
    else:
        rows = [expr(r) for r in value.items]
    out = [prefix + "[" + rows[0] + ","]
    out += [pad + r + "," for r in rows[1:-1]]
    out.append(pad + rows[-1] + "]")
    return out


def _args(args) -> str:
    return ", ".join((f"{a.name} = {expr(a.value)}" if a.name else expr(a.value)) for a in args)


def _loop_head(f: nodes.For) -> str:
    names = f.vars[0] if len(f.vars) == 1 else "(" + ", ".join(f.vars) + ")"
    if isinstance(f.source, nodes.RangeSource):
        src = f"{expr(f.source.lo)}..{expr(f.source.hi)}"
    else:
        src = expr(f.source.expr)
    return f"for {names} in {src}"


def _settings_inline(s: nodes.Settings) -> str | None:
    if not all(isinstance(e, nodes.SettingValue) for e in s.entries):
        return None
    if not s.entries:
        return "{ }"
    return "{ " + "; ".join(f"{e.key} = {expr(e.value)}" for e in s.entries) + " }"


class _Printer:
    def __init__(self, module: nodes.Module):
        self.lines: list[str] = []
        self.pending = sorted(module.comments, key=lambda c: (c.line, c.col))
        self.blank_lines = module.blank_lines if hasattr(module, "blank_lines") else frozenset()

    # -- comments
    def _blank_between(self, a: int, b: int) -> bool:
        return any(a < ln < b for ln in self.blank_lines)

    def _leading(self, before_line: int, depth: int) -> None:
        last = None
        while self.pending and self.pending[0].line < before_line:
            c = self.pending.pop(0)
            if last is not None and self._blank_between(last, c.line):
                self.lines.append("")
            self.lines.append(INDENT * depth + c.text)
            last = c.line
        # a blank line between a comment block and what follows (e.g. a file header) is kept
        if last is not None and self._blank_between(last, before_line):
            self.lines.append("")

    def _trailing(self, line: int) -> None:
        if self.pending and self.pending[0].line == line and self.lines:
            self.lines[-1] += "  " + self.pending.pop(0).text

    def _stmt_start(self, node, depth: int, prev_end: int | None) -> None:
        sp = node.span
        if sp is None:
            return
        if prev_end is not None and any(prev_end < ln < sp.line for ln in self.blank_lines):
            if self.lines and self.lines[-1].strip():
                self.lines.append("")
        self._leading(sp.line, depth)

    def block(self, stmts, depth: int, close_line: int | None) -> None:
        prev_end = None
        for s in stmts:
            self._stmt_start(s, depth, prev_end)
            self.stmt(s, depth)
            prev_end = s.span.end_line if s.span else prev_end
        if close_line is not None:
            self._leading(close_line, depth)

    def emit(self, depth: int, text: str, span) -> None:
        self.lines.append(INDENT * depth + text)
        if span is not None:
            self._trailing(span.end_line)

    def emit_many(self, depth: int, texts: list[str], span) -> None:
        for t in texts:
            self.lines.append(INDENT * depth + t)
        if span is not None:
            self._trailing(span.end_line)

    def open_block(self, depth: int, head: str, span, children=()) -> None:
        self.lines.append(INDENT * depth + head + " {")
        # a comment on the opening line belongs here unless a child starts on that line before it
        first = next((c.span.line for c in children if getattr(c, "span", None) is not None), None)
        if span is not None and (first is None or first > span.line):
            self._trailing(span.line)

    def close_block(self, depth: int, span) -> None:
        if span is not None:
            self._leading(span.end_line, depth + 1)
        self.lines.append(INDENT * depth + "}")
        if span is not None:
            self._trailing(span.end_line)

    # -- statements
    def one_line(self, s) -> str | None:
        """The single-line text of a statement, or None if it needs a block."""
        if isinstance(s, nodes.StateDecl):
            return f"state {lvalue(s.target)} in [{expr(s.lo)}, {expr(s.hi)}]"
        if isinstance(s, nodes.Der):
            return f"der {lvalue(s.target)} {s.op} {expr(s.expr)}"
        if isinstance(s, nodes.Param):
            return f"param {s.name} = {expr(s.value)}"
        if isinstance(s, nodes.SubsystemInst):
            return f"subsystem {lvalue(s.target)} = {s.template}({_args(s.args)})"
        if isinstance(s, nodes.CouplingInst):
            return f"coupling {lvalue(s.target)} <- {lvalue(s.source)} = {s.template}({_args(s.args)})"
        if isinstance(s, nodes.CouplingInline) and len(s.body) == 1:
            return f"coupling {lvalue(s.target)} <- {lvalue(s.source)}: {self.one_line(s.body[0])}"
        if isinstance(s, nodes.For) and len(s.body) == 1:
            inner = self.one_line(s.body[0])
            if inner is not None:
                return f"{_loop_head(s)}: {inner}"
        if isinstance(s, (nodes.Lyapunov, nodes.Verify)):
            inline = _settings_inline(s.settings)
            if inline is not None:
                return f"{self._settings_head(s)} {inline}"
        return None

    @staticmethod
    def _settings_head(s) -> str:
        if isinstance(s, nodes.Verify):
            return "verify"
        head = f"lyapunov {s.kind}"
        if s.targets:
            head += " for " + ", ".join(lvalue(t) for t in s.targets)
        return head

    def stmt(self, s, depth: int) -> None:
        text = self.one_line(s)
        if text is not None and (len(INDENT * depth + text) <= MAX_WIDTH or not self._has_block_form(s)):
            if isinstance(s, nodes.Param):
                self.emit_many(depth, _value_lines(f"param {s.name} = ", s.value), s.span)
            else:
                self.emit(depth, text, s.span)
            return
        if isinstance(s, nodes.For):
            self.open_block(depth, _loop_head(s), s.span, s.body)
            self.block(s.body, depth + 1, None)
            self.close_block(depth, s.span)
        elif isinstance(s, nodes.CouplingInline):
            self.open_block(depth, f"coupling {lvalue(s.target)} <- {lvalue(s.source)}", s.span, s.body)
            self.block(s.body, depth + 1, None)
            self.close_block(depth, s.span)
        elif isinstance(s, nodes.SubsystemInline):
            self.open_block(depth, f"subsystem {lvalue(s.target)}", s.span, s.body)
            self.block(s.body, depth + 1, None)
            self.close_block(depth, s.span)
        elif isinstance(s, (nodes.Lyapunov, nodes.Verify)):
            self.settings(self._settings_head(s), s.settings, depth)
        else:
            raise TypeError(f"cannot format {s!r}")

    @staticmethod
    def _has_block_form(s) -> bool:
        return isinstance(s, (nodes.For, nodes.CouplingInline, nodes.Lyapunov, nodes.Verify))

    def settings(self, head: str, st: nodes.Settings, depth: int) -> None:
        self.open_block(depth, head, st.span, st.entries)
        prev_end = None
        for e in st.entries:
            self._stmt_start(e, depth + 1, prev_end)
            if isinstance(e, nodes.SettingValue):
                self.emit_many(depth + 1, _value_lines(f"{e.key} = ", e.value), e.span)
            else:
                inline = _settings_inline(e.block)
                text = f"{lvalue(e.key)} {inline}" if inline is not None else None
                if text is not None and len(INDENT * (depth + 1) + text) <= MAX_WIDTH:
                    self.emit(depth + 1, text, e.span)
                else:
                    self.settings(lvalue(e.key), e.block, depth + 1)
            prev_end = e.span.end_line if e.span else prev_end
        self.close_block(depth, st.span)

    # -- top level
    def item(self, it) -> None:
        if isinstance(it, nodes.Import):
            self.emit(0, f"import {it.module}" if it.module is not None else f'import "{it.path}"', it.span)
        elif isinstance(it, nodes.Template):
            kw = "coupling template" if it.is_coupling else "template"
            params = ", ".join(
                (f"state {p.name}" if p.is_state else p.name + (f" = {expr(p.default)}" if p.default is not None else ""))
                for p in it.params)
            self.open_block(0, f"{kw} {it.name}({params})", it.span, it.body)
            self.block(it.body, 1, None)
            self.close_block(0, it.span)
        elif isinstance(it, nodes.Network):
            self.open_block(0, f"network {it.name}", it.span, it.body)
            self.block(it.body, 1, None)
            self.close_block(0, it.span)
        else:
            raise TypeError(f"cannot format {it!r}")

    def module(self, m: nodes.Module) -> str:
        prev = None
        for it in m.items:
            if prev is not None and not (isinstance(prev, nodes.Import) and isinstance(it, nodes.Import)):
                self.lines.append("")
            elif prev is not None and it.span and prev.span and any(
                    prev.span.end_line < ln < it.span.line for ln in self.blank_lines):
                self.lines.append("")
            if it.span is not None:
                self._leading(it.span.line, 0)
            self.item(it)
            prev = it
        while self.pending:
            if self.lines and m.items:
                pass
            self.lines.append(self.pending.pop(0).text)
        return "\n".join(self.lines).rstrip("\n") + "\n" if self.lines else ""


def format_module(m: nodes.Module) -> str:
    return _Printer(m).module(m)
