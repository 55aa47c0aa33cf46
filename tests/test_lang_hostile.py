"""Hostile input to the front end: every one is a model error (exit 3) with a diagnostic at
file:line:col, from every command, never an internal error (exit 70) or a traceback.

Inputs run in-process through `cvnl_lang.cli.main` (as in tests/test_lang_diagnostics.py); the
200,000-term sum also runs as a fresh `cvnlc check` process, timed."""
from __future__ import annotations

import contextlib
import io
import re
import subprocess
import sys
import time
from fractions import Fraction
from pathlib import Path

import pytest

from cvnl_lang.cli import main

ROOT = Path(__file__).resolve().parent.parent
TOY2 = (ROOT / "examples" / "toy" / "toy2.net").read_text(encoding="utf-8")


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _assert_model_error(rc, err, path: Path, code: str, line: int | None = None, col: int | None = None):
    assert rc == 3, err[-3000:]
    assert "Traceback" not in err and "internal error" not in err, err[-3000:]
    found = re.findall(rf"^{re.escape(str(path))}:(\d+):(\d+): error\[{code}\]", err, re.M)
    assert found, err[-3000:]
    if line is not None:
        assert (str(line), str(col)) in found, err[-3000:]


def _toy2(tmp_path: Path, old: str, new: str, name: str = "hostile.net") -> Path:
    assert old in TOY2
    p = tmp_path / name
    p.write_text(TOY2.replace(old, new, 1), encoding="utf-8")
    return p


def _model(tmp_path: Path, text: str, name: str = "hostile.net") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def _one_state(expr: str, domain: str = "[-1, 1]", before: str = "") -> str:
    return (f"network h {{\n{before}  subsystem A {{\n    state x in {domain}\n"
            f"    der x = {expr}\n  }}\n}}\n")


def _where(text: str, needle: str) -> tuple[int, int]:
    """Line and column (1-based) of the first occurrence of needle."""
    k = text.index(needle)
    return text.count("\n", 0, k) + 1, k - (text.rfind("\n", 0, k) + 1) + 1


# ---------------------------------------------------------------- inputs that crashed `verify` (exit 70)
# name -> (the edit of toy2, diagnostic code, the text the diagnostic points at)
USED_TO_CRASH_VERIFY = {
    "huge exponent": (("der z = -z - z^3", "der z = -z - z^100000000"), "E214", "100000000"),
    "domain beyond the doubles": (("state x in [-2, 2]", "state x in [-1e400, 1e400]"), "E214", "1e400"),
    "domain beyond the limit": (("state x in [-2, 2]", "state x in [-1e300, 1e300]"), "E214", "-1e300"),
    "coefficient beyond the doubles": (("der y = -x - y", "der y = -x - 1e400 * y"), "E214", "1e400"),
    "number rounding to zero": (("der y = -x - y", "der y = -x - y / 1e-400"), "E214", "1e-400"),
    "degree beyond the limit": (("der z = -z - z^3", "der z = -z - (z^64)^64"), "E214", "der z ="),
    "a name too long for a file name": (("state y in", "state " + "y" * 300 + " in"), "E007", "y" * 300),
}


@pytest.mark.parametrize("case", sorted(USED_TO_CRASH_VERIFY))
def test_what_crashed_verify_is_a_model_error_of_every_command(case, tmp_path):
    (old, new), code, at = USED_TO_CRASH_VERIFY[case]
    model = _toy2(tmp_path, old, new)
    line, col = _where(model.read_text(encoding="utf-8"), at)
    for argv in (["check", str(model)], ["compile", str(model), "-o", str(tmp_path / "c")],
                 ["verify", str(model), "-o", str(tmp_path / "v"), "--no-plots"]):
        rc, _, err = _run(argv)
        _assert_model_error(rc, err, model, code, line, col)


def test_parameters_that_overflow_are_model_errors(tmp_path):
    cases = [("param mu = 1e300 * 1e300\n", "E214", 2, 14, "about 1e+600"),
             ("param mu = exp(1000)\n", "E214", 2, 14, "overflows"),
             ("param mu = 1e300 * 2^40\n", "E214", 2, 14, "range of a double"),
             ("param mu = 9^9^9\n", "E214", 2, 16, "exponent 387420489 is too large"),
             ("param mu = log(-sin(1))\n", "E211", 2, 14, "undefined")]
    for k, (param, code, line, col, text) in enumerate(cases):
        model = _model(tmp_path, _one_state("-x - mu * x^3", before="  " + param), f"p{k}.net")
        rc, _, err = _run(["check", str(model)])
        _assert_model_error(rc, err, model, code, line, col)
        assert text in err
        assert "unknown name `mu`" not in err  # its definition failed; its uses stay quiet
    for k, (old, new) in enumerate([("[-1, 1]", "[-1, 1e500]"), ("-x", "-x * " + "7" * 5000)]):
        model = _model(tmp_path, _one_state("-x").replace(old, new), f"n{k}.net")
        rc, _, err = _run(["check", str(model)])
        _assert_model_error(rc, err, model, "E214")


def test_the_limits_are_inclusive(tmp_path):
    ok = _model(tmp_path, _one_state("-x - x^32 + 0 * 2^64 * x - 1e300 * 1e-300 * x", "[-1e6, 1e6]"))
    rc, _, err = _run(["check", str(ok)])
    assert rc == 0, err


# ---------------------------------------------------------------- shapes
def test_a_ragged_matrix_is_reported_at_its_row(tmp_path):
    model = _model(tmp_path, _one_state("-x", before="  param M = [[0, 1], [1]]\n"))
    rc, _, err = _run(["check", str(model)])
    _assert_model_error(rc, err, model, "E209", 2, 22)
    assert "ragged matrix: row 2 is a list of 1, row 1 is a list of 2" in err
    mixed = _model(tmp_path, _one_state("-x", before="  param M = [[0, 1], 1]\n"), "mixed.net")
    rc, _, err = _run(["check", str(mixed)])
    _assert_model_error(rc, err, mixed, "E209", 2, 22)


def test_the_empty_network_and_file_are_model_errors(tmp_path):
    for text, code in (("network h {\n}\n", "E203"), ("", "E108"), ("# only a comment\n", "E108")):
        model = _model(tmp_path, text)
        rc, _, err = _run(["check", str(model)])
        _assert_model_error(rc, err, model, code, 1, 1)


def test_classic_mistakes_have_their_diagnostics(tmp_path):
    cases = [(_one_state("-x + x / 0"), "E211", 4, 18),
             (_one_state("-x + x / (1 - 1)"), "E211", 4, 18),
             (_one_state("-x", "[1, -1]"), "E206", 3, 5),
             (_one_state("-x + nan * x"), "E101", 4, 18),
             (_one_state("-x", "[-inf, inf]"), "E101", 3, 18),
             (_one_state("-x").replace("    der", "    state x in [-1, 1]\n    der"), "E102", 4, 11)]
    for k, (text, code, line, col) in enumerate(cases):
        model = _model(tmp_path, text, f"m{k}.net")
        rc, _, err = _run(["check", str(model)])
        _assert_model_error(rc, err, model, code, line, col)


# ---------------------------------------------------------------- size and nesting
def _flat_sum(n: int) -> str:
    return _one_state("-x" + " + 0*x" * n)


@pytest.mark.slow
def test_a_200000_term_sum_is_refused_quickly_with_a_true_message(tmp_path):
    model = _model(tmp_path, _flat_sum(200_000))
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "cvnl_lang.cli", "check", str(model)], capture_output=True,
                          text=True, timeout=60)
    elapsed = time.perf_counter() - start
    _assert_model_error(proc.returncode, proc.stderr, model, "E006", 4, 13)
    assert "more than 100,000 parts" in proc.stderr and "nested" not in proc.stderr
    assert elapsed < 5, f"{elapsed:.1f} s"
    assert len(proc.stderr) < 2000  # the 1.2 MB source line is shown cut around the error


@pytest.mark.slow
def test_flat_chains_are_not_nesting(tmp_path):
    # 5,000 terms (far more than the 200 levels of nesting allowed, and than Python's recursion
    # limit) and a long product, mixed operators
    sums = _one_state("-x" + " + 0*x - 0*x" * 2500 + " + 0*(" + "+".join(["1"] * 300) + ")")
    products = _one_state("-x" + " * 2 / 2" * 1000)
    for k, text in enumerate((sums, products)):
        model = _model(tmp_path, text, f"c{k}.net")
        rc, _, err = _run(["check", str(model)])
        assert rc == 0, err
        rc, out, err = _run(["fmt", str(model)])
        assert rc == 0 and out.count("\n") == text.count("\n"), err


def test_a_long_chain_lowers_to_a_shallow_tree_of_the_same_value():
    from cvnl_lang.diagnostics import DiagnosticBag
    from cvnl_lang.semantics.checks import measure
    from cvnl_lang.semantics.expressions import Scope, evaluate
    from cvnl_lang.syntax.parser import parse_text

    def lowered(expr: str):
        net = parse_text(f"network n {{ param p = {expr} }}").items[0]
        return evaluate(net.body[0].value, Scope(DiagnosticBag()))

    signs = [" - " if k % 3 else " + " for k in range(1000)]
    v = lowered("1" + "".join(signs[k] + str(k + 1) for k in range(1, 1000)))
    assert v.value == 1 + sum(-(k + 1) if k % 3 else k + 1 for k in range(1, 1000))
    assert measure(v.expr)[1] < 50
    ops = [" / " if k % 4 == 0 else " * " for k in range(300)]
    v = lowered("2" + "".join(ops[k] + str(k % 5 + 1) for k in range(1, 300)))
    want = Fraction(2)
    for k in range(1, 300):
        want = want / (k % 5 + 1) if k % 4 == 0 else want * (k % 5 + 1)
    assert v.value == want
    assert measure(v.expr)[1] < 50


@pytest.mark.parametrize("ops", ["+-", "*/"])
def test_the_parser_counts_a_chain_as_deep_as_its_lowering(ops):
    from cvnl_lang.diagnostics import DiagnosticBag
    from cvnl_lang.semantics.checks import measure
    from cvnl_lang.semantics.expressions import Scope, evaluate
    from cvnl_lang.syntax import nodes
    from cvnl_lang.syntax.parser import parse_text

    for n in (2, 31, 32, 33, 64, 65, 97, 1000):
        text = "x" + "".join(f" {ops[k % 2]} x" for k in range(n - 1))
        net = parse_text(f"network n {{ subsystem A {{ state x in [-1, 1]; der x = {text} }} }}").items[0]
        v = evaluate(net.body[0].body[1].expr, Scope(DiagnosticBag(), states={"x": "A"}))
        assert measure(v.expr)[1] - 1 <= nodes.lowered_chain_depth(n)  # measure counts the leaves too


@pytest.mark.slow
def test_deep_nesting_is_refused_and_parentheses_are_free(tmp_path):
    parens = _model(tmp_path, _one_state("-x + " + "(" * 10_000 + "x" + ")" * 10_000 + " - x"), "parens.net")
    rc, _, err = _run(["check", str(parens)])
    assert rc == 0, err[-2000:]  # parentheses group, they are not nodes: 10,000 of them nest nothing
    for k, expr in enumerate(["-x + " + "(x + " * 10_000 + "x" + ")" * 10_000,
                              "-x + " + "-" * 10_000 + "x",
                              "-x + " + "sin(" * 10_000 + "x" + ")" * 10_000]):
        model = _model(tmp_path, _one_state(expr), f"deep{k}.net")
        rc, _, err = _run(["check", str(model)])
        _assert_model_error(rc, err, model, "E005")
        assert "nested more than 200 levels deep" in err
        rc, _, err = _run(["fmt", str(model)])
        assert rc == 3 and "Traceback" not in err


def test_nesting_beyond_what_later_passes_take_is_refused_after_lowering(tmp_path):
    # 150 levels pass the parser (200) but not the lowered-depth limit (100) that sympy can take
    sines = _model(tmp_path, _one_state("-" + "sin(" * 150 + "x" + ")" * 150), "sines.net")
    params = "".join(f"  param p{k} = sin(p{k - 1})\n" for k in range(1, 150))
    chained = _model(tmp_path, _one_state("-x - p149 * x^3", before="  param p0 = 1\n" + params), "chain.net")
    for model in (sines, chained):
        line, col = _where(model.read_text(encoding="utf-8"), "der x")
        for argv in (["check", str(model)], ["verify", str(model), "-o", str(tmp_path / "v"), "--no-plots"]):
            rc, _, err = _run(argv)
            _assert_model_error(rc, err, model, "E215", line, col)
            assert "more than the limit 100" in err


def test_an_expanded_sum_beyond_the_size_limit_is_refused(tmp_path):
    # p is a tree of 199 parts, substituted in each of the sum's terms
    ones = "  param p = " + " + ".join(["1"] * 100) + "\n"
    ok = _model(tmp_path, _one_state("-x + 0 * x * sum(k in 1..1000: p)", before=ones), "ok.net")
    rc, _, err = _run(["check", str(ok)])
    assert rc == 0, err
    big = _model(tmp_path, _one_state("-x + 0 * x * sum(k in 1..10000: p)", before=ones), "big.net")
    rc, _, err = _run(["check", str(big)])
    _assert_model_error(rc, err, big, "E215", 5, 5)
    assert "more than the limit 1,000,000" in err


def test_nested_loops_and_sums_share_one_expansion_budget(tmp_path, monkeypatch):
    from cvnl_lang.semantics import expressions

    monkeypatch.setattr(expressions, "MAX_EXPANSIONS", 1000)
    sums = _model(tmp_path, _one_state("-x + sum(i in 1..100: sum(j in 1..100: 0 * x))"), "sums.net")
    loops = _model(tmp_path, "network h {\n  for i in 1..100 {\n    for j in 1..100 { param p = 1 }\n  }\n"
                   "  subsystem A { state x in [-1, 1]; der x = -x }\n}\n", "loops.net")
    for model, at in ((sums, "sum(j"), (loops, "1..100 { param")):
        rc, _, err = _run(["check", str(model)])
        _assert_model_error(rc, err, model, "E215", *_where(model.read_text(encoding="utf-8"), at))
        assert "more than 1,000 loop iterations and sum terms in all" in err and err.count("error[") == 1


@pytest.mark.slow
def test_a_sum_of_a_hundred_million_terms_is_refused_at_the_budget(tmp_path):
    model = _model(tmp_path, _one_state("-x + sum(i in 1..10000: sum(j in 1..10000: 0 * x))"))
    rc, _, err = _run(["check", str(model)])
    _assert_model_error(rc, err, model, "E215", *_where(model.read_text(encoding="utf-8"), "sum(j"))


# ---------------------------------------------------------------- names and bytes
def test_a_one_megabyte_identifier_is_refused_and_not_echoed(tmp_path):
    model = _model(tmp_path, _one_state("-x").replace("state x", "state " + "x" * 2 ** 20))
    rc, _, err = _run(["check", str(model)])
    _assert_model_error(rc, err, model, "E007", 3, 11)
    assert "a name of 1,048,576 characters: names are limited to 64" in err
    assert len(err) < 2000
    indexed = _model(tmp_path, _one_state("-x[1]").replace("state x", "state x" + "[123456789]" * 8), "idx.net")
    rc, _, err = _run(["check", str(indexed)])
    _assert_model_error(rc, err, indexed, "E007", 3, 11)


def test_bytes_that_are_not_utf8_are_located(tmp_path):
    model = tmp_path / "latin1.net"
    model.write_bytes(_one_state("-x").encode().replace(b"der x", b"# caf\xe9\n    der x"))
    for argv in (["check", str(model)], ["fmt", str(model)]):
        rc, _, err = _run(argv)
        _assert_model_error(rc, err, model, "E001", 4, 10)
        assert "byte 0xe9" in err
    bom = tmp_path / "bom.net"
    bom.write_bytes(b"\xef\xbb\xbf" + _one_state("-x").encode())
    assert _run(["check", str(bom)])[0] == 0


def test_weights_that_are_not_finite_are_refused(tmp_path):
    np = pytest.importorskip("numpy")
    for name, n in (("A", 2), ("B", 1)):
        w0 = np.ones((30, n), dtype=">f4")
        w0[3, 0] = np.inf
        b0 = np.zeros(30, dtype=np.float16)
        b0[2] = np.nan
        np.savez(tmp_path / f"{name}.npz", W0=w0, b0=b0, W1=np.ones((1, 30)), b1=np.zeros(1))
    model = _toy2(tmp_path, "lyapunov quadratic { Q = identity }",
                  'lyapunov quadratic { Q = identity }\n  lyapunov weights { path = "{name}.npz" }')
    rc, _, err = _run(["check", str(model)])
    _assert_model_error(rc, err, model, "E303", 26, 29)
    assert "W0, b0 have nan or inf entries" in err
    np.savez(tmp_path / "A.npz", W0=np.ones((30, 2)), b0=np.zeros(30), W1=np.ones((1, 30)), b1=np.zeros(1))
    np.savez(tmp_path / "B.npz", W0=np.ones((30, 1)), b0=np.zeros(30), W1=np.ones((1, 30)), b1=np.zeros(1))
    assert _run(["check", str(model)])[0] == 0
