"""Text -> syntax tree. The grammar is cvnl_lang/grammar/cvnl.lark (LALR, positions propagated).

Syntax errors become diagnostics E001 (unexpected character), E002 (unexpected token) and
E003 (unexpected end of input); they never escape as lark exceptions.
"""
from __future__ import annotations

import codecs
import re
from functools import lru_cache
from pathlib import Path

from lark import Lark, Token, Transformer
from lark.exceptions import UnexpectedCharacters, UnexpectedInput, UnexpectedToken

from cvnl_lang.diagnostics import Diagnostic, ModelError, Span
from cvnl_lang.syntax import nodes

GRAMMAR_PATH = Path(__file__).resolve().parent.parent / "grammar" / "cvnl.lark"

# Readable names for lark's terminal names in "expected ..." messages.
_KEYWORDS = ("import", "template", "coupling", "state", "in", "der", "param", "network", "subsystem",
             "lyapunov", "for", "verify", "sum")


_KEPT_TOKENS = ("NAME", "NUMBER", "STRING")

# Limits on what one file may ask of the parser. Names become file names and solver symbols
# (`box.<subsystem>.<candidate>.<state>.hi.smt2` holds two of them, and file names stop at 255
# bytes); an expression's parts are counted while it is parsed, so a runaway expression is refused
# after the first MAX_EXPR_NODES parts instead of after all of them.
MAX_NAME_LENGTH = 64
MAX_EXPR_NODES = 100_000


class _SourceLimit(Exception):
    """Raised from inside the parser when the input exceeds a limit; carries its diagnostic."""

    def __init__(self, diagnostic: Diagnostic):
        super().__init__(diagnostic.message)
        self.diagnostic = diagnostic


class _Meta:
    """Start and end of a rule's source text, from its first and last child.

    The parser builds the syntax tree while parsing (lark's embedded transformer), which spares
    building a lark tree and walking it a second time; every token is kept so that a rule's
    span starts at its keyword, and punctuation is dropped here."""

    __slots__ = ("line", "column", "end_line", "end_column", "empty")

    def __init__(self, children):
        first = last = None
        for c in children:
            sp = _child_pos(c)
            if sp is not None:
                if first is None:
                    first = sp
                last = sp
        self.empty = first is None
        if first is not None:
            self.line, self.column = first[0], first[1]
            self.end_line, self.end_column = last[2], last[3]


def _child_pos(c):
    if isinstance(c, Token):
        return (c.line, c.column, c.end_line, c.end_column)
    sp = getattr(c, "span", None)
    if sp is not None:
        return (sp.line, sp.col, sp.end_line, sp.end_col)
    if isinstance(c, tuple):  # loop heads and top-level item lists
        inner = [x for x in (_child_pos(y) for y in c) if x is not None]
        if inner:
            return (inner[0][0], inner[0][1], inner[-1][2], inner[-1][3])
    return None


def _with_meta(method):
    def wrapped(self, children):
        for c in children:
            if isinstance(c, Token) and c.type == "NAME" and len(c) > MAX_NAME_LENGTH:
                raise _SourceLimit(Diagnostic(
                    "E007", f"a name of {len(c):,} characters: names are limited to {MAX_NAME_LENGTH}",
                    Span(self.path, c.line, c.column, c.line, c.column + 1)))
        meta = _Meta(children)
        kept = [c for c in children if not (isinstance(c, Token) and c.type not in _KEPT_TOKENS)]
        return method(self, meta, kept)
    wrapped.__name__ = method.__name__
    return wrapped


class _SpanTransformer(Transformer):
    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        for name, fn in list(vars(cls).items()):
            if not name.startswith("_") and callable(fn):
                setattr(cls, name, _with_meta(fn))


@lru_cache(maxsize=1)
def _parser() -> Lark:
    # cache=True stores the LALR tables in the temp dir: `cvnlc check` stays well under a second.
    return Lark(GRAMMAR_PATH.read_text(encoding="utf-8"), parser="lalr", lexer="contextual",
                keep_all_tokens=True, maybe_placeholders=True, transformer=_ACTIVE, cache=True)


def _tok_span(path: str, t: Token) -> Span:
    return Span(path, t.line, t.column, t.end_line, t.end_column)


def _meta_span(path: str, meta) -> Span | None:
    if getattr(meta, "empty", True):
        return None
    return Span(path, meta.line, meta.column, meta.end_line, meta.end_column)


class _ToAst(_SpanTransformer):
    """lark tree -> ast nodes; every node gets the span of its source text."""

    def __init__(self, path: str = "<string>"):
        super().__init__()
        self._begin(path)

    def _begin(self, path: str) -> None:
        """Reset before each parse: spans get this path, expression sizes start from zero."""
        self.path = path
        # id(expression node) -> its number of parts, for the nodes not yet taken by a parent;
        # every node stays alive in the tree being built, so no id is reused during one parse
        self._sizes: dict[int, int] = {}

    def _s(self, meta):
        return _meta_span(self.path, meta)

    def _sized(self, node, children):
        size = 1
        for c in children:
            if not isinstance(c, Token):
                size += self._sizes.pop(id(c), 0)
        if size > MAX_EXPR_NODES:
            raise _SourceLimit(Diagnostic(
                "E006", f"expression too large: more than {MAX_EXPR_NODES:,} parts (numbers, names, operators)",
                node.span, hint="give repeated parts a name with `param`, or write a regular sum as "
                                "sum(k in a..b: ...)"))
        self._sizes[id(node)] = size
        return node

    # -- top level
    def start(self, meta, items):
        return tuple(i for i in items if i is not None)

    def empty(self, meta, _):
        return None

    def atom(self, meta, c):  # "(" expr ")": parentheses are not nodes
        return c[0]

    def import_module(self, meta, c):
        return nodes.Import(module=str(c[0]), span=self._s(meta))

    def import_file(self, meta, c):
        return nodes.Import(path=str(c[0])[1:-1], span=self._s(meta))

    def _params(self, c):
        return tuple(p for p in c if p is not None)

    def _template(self, meta, c, is_coupling: bool):
        name, *rest = c
        params = [p for p in rest if isinstance(p, nodes.ParamDecl)]
        body = tuple(s for s in rest if s is not None and not isinstance(s, nodes.ParamDecl))
        return nodes.Template(str(name), tuple(params), body, is_coupling, span=self._s(meta))

    def template_def(self, meta, c):
        return self._template(meta, c, False)

    def coupling_template_def(self, meta, c):
        return self._template(meta, c, True)

    def value_param(self, meta, c):
        return nodes.ParamDecl(str(c[0]), c[1], False, span=self._s(meta))

    def state_param(self, meta, c):
        return nodes.ParamDecl(str(c[0]), None, True, span=self._s(meta))

    # -- body statements
    def state_decl(self, meta, c):
        return nodes.StateDecl(c[0], c[1], c[2], span=self._s(meta))

    def der_set(self, meta, c):
        return nodes.Der(c[0], "=", c[1], span=self._s(meta))

    def der_add(self, meta, c):
        return nodes.Der(c[0], "+=", c[1], span=self._s(meta))

    def param_stmt(self, meta, c):
        return nodes.Param(str(c[0]), c[1], span=self._s(meta))

    def lvalue(self, meta, c):
        return nodes.LValue(str(c[0]), tuple(c[1:]), span=self._s(meta))

    lvalue_key = lvalue

    def setting_key(self, meta, c):
        k = c[0]
        if isinstance(k, Token):
            return nodes.LValue(str(k), (), span=_tok_span(self.path, k))
        return k

    def for_stmt(self, meta, c):
        (names, source), *body = c
        return nodes.For(names, source, tuple(s for s in body if s is not None), span=self._s(meta))

    net_for = for_stmt

    def loop_head(self, meta, c):
        return (c[0], c[1])

    def loop_vars(self, meta, c):
        return tuple(str(t) for t in c)

    def range_source(self, meta, c):
        return nodes.RangeSource(c[0], c[1], span=self._s(meta))

    def list_source(self, meta, c):
        return nodes.ListSource(c[0], span=self._s(meta))

    # -- network
    def network_def(self, meta, c):
        return nodes.Network(str(c[0]), tuple(s for s in c[1:] if s is not None), span=self._s(meta))

    def _args(self, c):
        return tuple(a for a in c if a is not None)

    def subsystem_inst(self, meta, c):
        return nodes.SubsystemInst(c[0], str(c[1]), self._args(c[2:]), span=self._s(meta))

    def subsystem_inline(self, meta, c):
        return nodes.SubsystemInline(c[0], tuple(s for s in c[1:] if s is not None), span=self._s(meta))

    def named_arg(self, meta, c):
        return nodes.Arg(str(c[0]), c[1], span=self._s(meta))

    def positional_arg(self, meta, c):
        return nodes.Arg(None, c[0], span=self._s(meta))

    def coupling_inst(self, meta, c):
        return nodes.CouplingInst(c[0], c[1], str(c[2]), self._args(c[3:]), span=self._s(meta))

    def coupling_inline(self, meta, c):
        return nodes.CouplingInline(c[0], c[1], tuple(d for d in c[2:] if d is not None), span=self._s(meta))

    coupling_block = coupling_inline

    def lyapunov_stmt(self, meta, c):
        kind, *rest = c
        settings = rest[-1]
        targets = tuple(t for t in rest[:-1] if t is not None)
        return nodes.Lyapunov(str(kind), targets, settings, span=self._s(meta))

    def verify_stmt(self, meta, c):
        return nodes.Verify(c[0], span=self._s(meta))

    def settings_block(self, meta, c):
        return nodes.Settings(tuple(e for e in c if e is not None), span=self._s(meta))

    def setting_value(self, meta, c):
        return nodes.SettingValue(str(c[0]), c[1], span=self._s(meta))

    def setting_block(self, meta, c):
        return nodes.SettingBlock(c[0], c[1], span=self._s(meta))

    def string_value(self, meta, c):
        t = c[0]
        return nodes.String(str(t)[1:-1], span=_tok_span(self.path, t))

    # -- expressions
    def number(self, meta, c):
        return self._sized(nodes.Number(str(c[0]), span=self._s(meta)), c)

    def name(self, meta, c):
        return self._sized(nodes.Name(str(c[0]), span=self._s(meta)), c)

    def call(self, meta, c):
        return self._sized(nodes.Call(str(c[0]), tuple(a for a in c[1:] if a is not None), span=self._s(meta)), c)

    def sum_over(self, meta, c):
        return self._sized(nodes.SumOver(str(c[0]), c[1], c[2], c[3], span=self._s(meta)), c)

    def list_literal(self, meta, c):
        return self._sized(nodes.ListLiteral(tuple(a for a in c if a is not None), span=self._s(meta)), c)

    def neg(self, meta, c):
        return self._sized(nodes.Neg(c[0], span=self._s(meta)), c)

    def _bin(op):  # noqa: N805  (a factory used in the class body)
        def f(self, meta, c):
            return self._sized(nodes.Binary(op, c[0], c[1], span=self._s(meta)), c)
        return f

    add, sub, mul, div = _bin("+"), _bin("-"), _bin("*"), _bin("/")

    def pow(self, meta, c):
        return self._sized(nodes.Power(c[0], c[1], span=self._s(meta)), c)

    def index(self, meta, c):
        return self._sized(nodes.Index(c[0], c[1], span=self._s(meta)), c)

    def member(self, meta, c):
        return self._sized(nodes.Member(c[0], str(c[1]), span=self._s(meta)), c)


_ACTIVE = _ToAst()


def _pattern_text(name: str) -> str:
    try:
        term = _parser().get_terminal(name)
    except KeyError:
        return name
    if term.pattern.type == "str":
        return f"`{term.pattern.value}`"
    return {"NAME": "a name", "NUMBER": "a number", "STRING": "a string"}.get(name, name.lower())


def _expected(names) -> str:
    shown = sorted({_pattern_text(n) for n in names if not n.startswith("$")})
    if len(shown) > 8:
        shown = shown[:8] + ["..."]
    return ", ".join(shown)


def syntax_diagnostic(e: UnexpectedInput, path: str, text: str) -> Diagnostic:
    if isinstance(e, UnexpectedCharacters):
        ch = text[e.pos_in_stream] if 0 <= e.pos_in_stream < len(text) else "?"
        hint = None
        if ch == "'":
            hint = 'strings use double quotes: "..."'
        return Diagnostic("E001", f"unexpected character {ch!r}", Span(path, e.line, e.column, e.line, e.column + 1),
                          hint=hint)
    if isinstance(e, UnexpectedToken) and e.token.type != "$END":
        t = e.token
        what = f"`{t}`" if t.type != "STRING" else "string"
        notes = (f"expected {_expected(e.expected)}",) if e.expected else ()
        hint = None
        expected = set(e.expected or ())
        if t.type == "STRING":
            hint = "strings are only allowed as setting values (e.g. path = \"nets/S1.pt\")"
        elif "COMMA" in expected and t.type in ("NAME", "NUMBER", "MINUS", "LPAR", "LSQB"):
            hint = "a `,` is missing before it?"
        elif "EQUAL" in expected and t.type == "PLUSEQUAL":
            hint = "`+=` adds a coupling term; a subsystem equation is `der x = ...`"
        return Diagnostic("E002", f"unexpected {what}", _tok_span(path, t), notes=notes, hint=hint)
    lines = text.splitlines() or [""]
    line = len(lines)
    col = len(lines[-1]) + 1
    expected = getattr(e, "expected", None) or ()
    notes = (f"expected {_expected(expected)}",) if expected else ()
    hint = None
    if text.count("{") > text.count("}"):
        hint = f"{text.count('{') - text.count('}')} `{{` not closed"
    return Diagnostic("E003", "unexpected end of file", Span(path, line, col, line, col + 1), notes=notes,
                      hint=hint)


def parse_text(text: str, path: str = "<string>") -> nodes.Module:
    """Parse one `.net` file; raises ModelError (E0xx) on a syntax error."""
    parser = _parser()
    _ACTIVE._begin(path)  # the embedded transformer stamps spans with this path
    try:
        items = parser.parse(text)
    except _SourceLimit as e:
        raise ModelError([e.diagnostic]) from None
    except UnexpectedInput as e:
        raise ModelError(_more_syntax_errors(parser, text, path, syntax_diagnostic(e, path, text))) from None
    except (ValueError, IndexError, RecursionError) as e:  # e.g. pathological nesting
        raise ModelError([Diagnostic("E004", f"input could not be parsed: {type(e).__name__}",
                                     Span(path, 1, 1, 1, 2))]) from None
    deep = _too_deep(items)
    if deep is not None:
        raise ModelError([Diagnostic("E005", f"expression nested more than {MAX_EXPR_DEPTH} levels deep",
                                     deep.span or Span(path, 1, 1, 1, 2),
                                     hint="split it with `param` definitions or a sum(k in a..b: ...)")])
    comments = collect_comments(text)
    blanks = frozenset(i for i, line in enumerate(text.splitlines(), start=1) if not line.strip())
    return nodes.Module(items, path, tuple(comments), blanks)


_STATEMENT_START = re.compile(r"\s*(state|der|param|subsystem|coupling|lyapunov|verify|import|for)\b")
MAX_SYNTAX_ERRORS = 20


def _more_syntax_errors(parser, text: str, path: str, first: Diagnostic) -> list[Diagnostic]:
    """Further syntax errors, found by blanking the offending line and parsing again.

    Only done when that line is a whole one-line statement (starts with a statement keyword and
    its brackets balance), so the re-parse sees the same file minus one statement and what it
    reports is a real error of the file, not an echo of the first one."""
    found = [first]
    lines = text.split("\n")
    while len(found) < MAX_SYNTAX_ERRORS:
        d = found[-1]
        k = (d.span.line - 1) if d.span else -1
        if not (0 <= k < len(lines)) or d.code == "E003":
            break
        line = lines[k]
        if not _STATEMENT_START.match(line) or any(line.count(a) != line.count(b) for a, b in ("{}", "[]", "()")):
            break
        # ... and the statement must end on that line: the next line starts a statement or closes a block
        rest = [ln for ln in lines[k + 1:] if ln.strip() and not ln.lstrip().startswith("#")]
        if rest and not (_STATEMENT_START.match(rest[0]) or rest[0].lstrip().startswith(("}", ";"))):
            break
        lines[k] = " " * len(line)
        _ACTIVE._begin(path)
        try:
            parser.parse("\n".join(lines))
            break
        except UnexpectedInput as e:
            nxt = syntax_diagnostic(e, path, "\n".join(lines))
            if nxt.span is None or nxt.span.line <= d.span.line or nxt.code == "E003":
                break
            found.append(nxt)
        except Exception:  # the embedded transformer on a partial file: stop quietly
            break
    return found


MAX_EXPR_DEPTH = 200  # every later pass walks expressions recursively; beyond this, refuse politely
_EXPR_TYPES = (nodes.Number, nodes.Name, nodes.String, nodes.Index, nodes.Member, nodes.Call, nodes.SumOver, nodes.ListLiteral,
               nodes.Neg, nodes.Binary, nodes.Power)


def _too_deep(items):
    """The first expression node nested deeper than MAX_EXPR_DEPTH (iterative: no recursion).

    Depth is that of the lowered expression: a flat chain `a + b + ... + z` is one sum, which
    lowering balances, so it counts nodes.lowered_chain_depth levels, not one per operator."""
    stack = [(it, 0) for it in items]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, tuple):
            stack.extend((x, depth) for x in node)
            continue
        if not hasattr(node, "__dataclass_fields__"):
            continue
        if isinstance(node, nodes.Binary):
            first, links = nodes.chain(node)
            d = depth + nodes.lowered_chain_depth(len(links) + 1)
            if d > MAX_EXPR_DEPTH:
                return node
            stack.append((first, d))
            stack.extend((link.right, d) for link in links)
            continue
        d = depth + 1 if isinstance(node, _EXPR_TYPES) else depth
        if d > MAX_EXPR_DEPTH:
            return node
        for name in node.__dataclass_fields__:
            if name != "span":
                stack.append((getattr(node, name), d))
    return None


def collect_comments(text: str) -> list[nodes.Comment]:
    """Comments are ignored by the grammar; the formatter re-inserts them by line.

    A '#' inside a string literal is not a comment; strings cannot span lines."""
    out = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        in_string = False
        for col, ch in enumerate(line, start=1):
            if ch == '"':
                in_string = not in_string
            elif ch == "#" and not in_string:
                out.append(nodes.Comment(line[col - 1:].rstrip(), lineno, col))
                break
    return out


def parse_file(path: str | Path) -> nodes.Module:
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ModelError([Diagnostic("E103", f"file not found: {p}", None)]) from None
    except OSError as e:
        raise ModelError([Diagnostic("E103", f"cannot read {p}: {e}", None)]) from None
    if data.startswith(codecs.BOM_UTF8):  # an editor's byte-order mark is not an error
        data = data[len(codecs.BOM_UTF8):]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ModelError([_not_utf8(data, e, str(p))]) from None
    return parse_text(text, str(p))


def _not_utf8(data: bytes, e: UnicodeDecodeError, path: str) -> Diagnostic:
    """Where the first byte that is not UTF-8 is, as a line and a column (in characters)."""
    before = data[:e.start]
    line_start = before.rfind(b"\n") + 1
    line = before.count(b"\n") + 1
    col = len(before[line_start:].decode("utf-8", errors="replace")) + 1
    return Diagnostic("E001", f"the file is not UTF-8 text: byte 0x{data[e.start]:02x} cannot be decoded",
                      Span(path, line, col, line, col + 1), hint="save the file as UTF-8")
