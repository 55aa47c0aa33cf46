"""The formatter: parse(fmt(f)) == parse(f) and fmt(fmt(f)) == fmt(f), over every example and
stdlib module, the diagnostics cases, and a hypothesis-generated corpus of syntax trees."""
from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cvnl_lang.cli import main
from cvnl_lang.diagnostics import ModelError
from cvnl_lang.syntax import nodes
from cvnl_lang.syntax.parser import parse_file, parse_text
from cvnl_lang.syntax.unparse import format_module

ROOT = Path(__file__).resolve().parent.parent
SCALE = float(os.environ.get("CVNL_FUZZ_SCALE", "1.0"))
FILES = sorted((ROOT / "examples").rglob("*.net")) + sorted((ROOT / "cvnl_lang/stdlib").glob("*.net"))
CASE_FILES = sorted((ROOT / "tests/lang_cases").rglob("*.net"))


def _parses(p: Path) -> bool:
    try:
        parse_file(p)
        return True
    except ModelError:
        return False


@pytest.mark.parametrize("path", FILES + [p for p in CASE_FILES if _parses(p)],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_round_trip_and_idempotence(path):
    m = parse_file(path)
    text = format_module(m)
    m2 = parse_text(text, str(path))
    assert m2 == m
    assert format_module(m2) == text
    # comments survive, in order
    assert [c.text for c in m2.comments] == [c.text for c in m.comments]


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_shipped_files_are_canonical(path):
    assert format_module(parse_file(path)) == path.read_text(encoding="utf-8")


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def test_fmt_cli_check_and_in_place(tmp_path):
    f = tmp_path / "m.net"
    f.write_text("network m{subsystem A{state x in[-1,1] # box\nder x=-x}}\n")
    rc, out, _ = _run(["fmt", str(f)])
    assert rc == 0
    assert out == "network m {\n  subsystem A {\n    state x in [-1, 1]  # box\n    der x = -x\n  }\n}\n"
    assert _run(["fmt", "--check", str(f)])[0] == 3
    assert _run(["fmt", "-i", str(f)])[0] == 0
    assert f.read_text() == out
    assert _run(["fmt", "--check", str(f)])[0] == 0
    f.write_text("network m {")
    rc, _, err = _run(["fmt", str(f)])
    assert rc == 3 and "E003" in err


def test_expression_printing_keeps_the_tree():
    src = "network n { param z = -(a + b)^2 - (-2)^2 + a - (b - c) + x^y^z - (x^y)^z + -a * -b / (c * d) }\n"
    m = parse_text(src)
    text = format_module(m)
    assert "param z = -(a + b)^2 - (-2)^2 + a - (b - c) + x^y^z - (x^y)^z + -a * -b / (c * d)" in text
    assert parse_text(text) == m


# ---------------------------------------------------------------- generated corpus
KEYWORDS = {"import", "template", "coupling", "state", "in", "der", "param", "network", "subsystem",
            "lyapunov", "for", "verify", "sum"}
# Small fixed vocabularies: generation stays fast (from_regex is slow) and names still collide
# with the contextual words of the language (target, source, identity, tanh).
names = st.sampled_from(["x", "x1", "S", "mu", "k", "A", "target", "source", "_t", "W", "alpha", "abc9",
                         "tanh", "identity", "e", "E1"])
numbers = st.builds(lambda i, frac, exp: f"{i}{frac}{exp}", st.integers(0, 10**6).map(str),
                    st.sampled_from(["", ".0", ".5", ".25", ".125", ".04"]),
                    st.sampled_from(["", "e3", "e-3", "E+2", "e0"]))
strings = st.sampled_from(["", "a.pt", "nets/{name}.npz", "x y", "LEVELS.json"])

leaves = st.one_of(numbers.map(nodes.Number), names.map(nodes.Name))


def _compound(children):
    return st.one_of(
        st.builds(nodes.Binary, st.sampled_from("+-*/"), children, children),
        st.builds(nodes.Neg, children),
        st.builds(nodes.Power, children, children),
        st.builds(nodes.Index, children, children),
        st.builds(nodes.Member, children, names),
        st.builds(nodes.Call, names, st.lists(children, max_size=3).map(tuple)),
        st.builds(nodes.SumOver, names, children, children, children),
        st.builds(nodes.ListLiteral, st.lists(children, max_size=3).map(tuple)),
    )


exprs = st.recursive(leaves, _compound, max_leaves=6)
lvalues = st.builds(nodes.LValue, names, st.lists(exprs, max_size=2).map(tuple))
ders = st.builds(nodes.Der, lvalues, st.sampled_from(["=", "+="]), exprs)
loop_sources = st.one_of(st.builds(nodes.RangeSource, exprs, exprs), st.builds(nodes.ListSource, exprs))
loop_vars = st.lists(names, min_size=1, max_size=3).map(tuple)
simple_body = st.one_of(st.builds(nodes.StateDecl, lvalues, exprs, exprs), ders,
                        st.builds(nodes.Param, names, exprs))
body_stmts = st.recursive(simple_body, lambda ch: st.builds(nodes.For, loop_vars, loop_sources,
                                                            st.lists(ch, max_size=3).map(tuple)), max_leaves=5)


def _settings(children):
    return st.builds(nodes.Settings, st.lists(st.one_of(
        st.builds(nodes.SettingValue, names, st.one_of(exprs, strings.map(nodes.String))),
        st.builds(nodes.SettingBlock, lvalues, children)), max_size=4).map(tuple))


settings_blocks = st.recursive(st.builds(nodes.Settings, st.lists(
    st.builds(nodes.SettingValue, names, st.one_of(exprs, strings.map(nodes.String))), max_size=3).map(tuple)),
    _settings, max_leaves=6)
args = st.lists(st.builds(nodes.Arg, st.one_of(st.none(), names), exprs), max_size=3).map(tuple)
simple_net = st.one_of(
    st.builds(nodes.Param, names, exprs),
    st.builds(nodes.SubsystemInst, lvalues, names, args),
    st.builds(nodes.SubsystemInline, lvalues, st.lists(body_stmts, max_size=3).map(tuple)),
    st.builds(nodes.CouplingInst, lvalues, lvalues, names, args),
    st.builds(nodes.CouplingInline, lvalues, lvalues, st.lists(ders, max_size=2).map(tuple)),
    st.builds(nodes.Lyapunov, names, st.lists(lvalues, max_size=2).map(tuple), settings_blocks),
    st.builds(nodes.Verify, settings_blocks),
)
net_stmts = st.recursive(simple_net, lambda ch: st.builds(nodes.For, loop_vars, loop_sources,
                                                          st.lists(ch, max_size=2).map(tuple)), max_leaves=4)
param_decls = st.one_of(st.builds(nodes.ParamDecl, names, st.one_of(st.none(), exprs), st.just(False)),
                        st.builds(nodes.ParamDecl, names, st.none(), st.just(True)))
items = st.one_of(
    st.builds(nodes.Import, module=names),
    st.builds(nodes.Import, path=strings),
    st.builds(nodes.Template, names, st.lists(param_decls, max_size=3).map(tuple),
              st.lists(body_stmts, max_size=4).map(tuple), st.booleans()),
    st.builds(nodes.Network, names, st.lists(net_stmts, max_size=5).map(tuple)),
)
modules = st.builds(nodes.Module, st.lists(items, max_size=3).map(tuple))


@pytest.mark.slow
@settings(max_examples=int(150 * SCALE) or 1, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(modules)
def test_generated_trees_round_trip(m):
    text = format_module(m)
    m2 = parse_text(text)
    assert m2 == m
    assert format_module(m2) == text


@settings(max_examples=int(60 * SCALE) or 1, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(modules, st.lists(st.tuples(st.integers(0, 200), st.sampled_from(["#", "# note", "#x = 1 # y", '# "q"'])),
                         max_size=4))
@pytest.mark.slow
def test_generated_comments_are_kept_and_fmt_is_idempotent(m, comments):
    lines = format_module(m).splitlines()
    for pos, text in comments:  # a comment at the end of some lines, or on a line of its own
        k = pos % (len(lines) + 1)
        if k < len(lines) and pos % 2:
            lines[k] += "  " + text
        else:
            lines.insert(k, text)
    src = "\n".join(lines) + "\n"
    parsed = parse_text(src)
    once = format_module(parsed)
    assert parse_text(once) == parsed
    assert format_module(parse_text(once)) == once
    assert sorted(c.text for c in parse_text(once).comments) == sorted(c.text for c in parsed.comments)


def test_crlf_and_byte_order_mark_are_accepted_and_normalised(tmp_path):
    f = tmp_path / "crlf.net"
    f.write_bytes(b"\xef\xbb\xbfnetwork m {\r\n  subsystem A { state x in [-1, 1]  # c\r\n der x = -x }\r\n}\r\n")
    assert _run(["check", str(f)])[0] == 0
    rc, out, _ = _run(["fmt", str(f)])
    assert rc == 0 and "\r" not in out and "\ufeff" not in out and "# c" in out
    assert _run(["fmt", "--check", str(f)])[0] == 3
