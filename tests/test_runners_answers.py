"""Runners: parse_output on recorded solver outputs; a known-answer battery against every available runner;
`cvnlc check-smt` table, exit codes and the missing-solver diagnostic."""
from __future__ import annotations

from fractions import Fraction

import pytest
import sympy as sp

from cvnl_lang.cli import main
from cvnl_lang.compiler.backends.smtlib import emit_obligations
from cvnl_lang.compiler.obligation import Constraint, Obligation
from cvnl_lang.verify.runners import (DELTA_SAT, ERROR, PROVED, REFUTED, TIMEOUT, UNKNOWN, all_runners,
                                      available_runners, get_runner)
from cvnl_lang.verify.runners.bindings import parse_protocol
from cvnl_lang.verify.runners.dreal import DrealRunner

# ---- recorded dReal 4 outputs (dReal exits 0 in every case, including a syntax error)
DREAL_UNSAT = "unsat\n"
DREAL_DELTA_SAT = "delta-sat with delta = 0.0001\nS1.x1 : [0.49999237060546875, 0.5000076293945312]\n" \
                  "S1.x2 : [-1.2, -1.19998779296875]\n"
DREAL_SYNTAX_ERROR_STDERR = "/tmp/f.smt2:3.10-3.15 : syntax error, unexpected SYMBOL\n"


def test_dreal_parse_output_recorded():
    p = DrealRunner.parse_output
    assert p(DREAL_UNSAT, "").kind == PROVED
    a = p(DREAL_DELTA_SAT, "")
    assert a.kind == DELTA_SAT and a.box["S1.x1"] == ("0.49999237060546875", "0.5000076293945312")
    assert a.kind not in (PROVED, REFUTED)  # a delta-sat box is a candidate only
    assert p("", DREAL_SYNTAX_ERROR_STDERR).kind == ERROR
    assert p("unsat\n", DREAL_SYNTAX_ERROR_STDERR).kind == ERROR  # never trust an answer after an error
    assert p("delta-sat with delta = 0.001\n", "").kind == DELTA_SAT
    assert p("unknown\n", "").kind == ERROR


def test_binding_protocol_recorded():
    assert parse_protocol("result: unsat\n", "").kind == PROVED
    a = parse_protocol("result: sat\nmodel: S1.x1 = 3/4\nmodel: S1.x2 = -1/1\n", "")
    assert a.kind == REFUTED and a.point == {"S1.x1": "3/4", "S1.x2": "-1"} and a.exact
    a = parse_protocol("result: sat\nmodel: x ~ 1.41421356237309504880168872420\n", "")
    assert a.kind == REFUTED and not a.exact
    assert parse_protocol("result: unknown\nreason: canceled\n", "").kind == UNKNOWN
    assert parse_protocol("error: Z3Exception: unknown constant x\n", "").kind == ERROR
    assert parse_protocol("", "Segmentation fault").kind == ERROR


# ---- a known-answer battery: tiny obligations with known truth, run on every available solver
X = sp.Symbol("K.x", real=True)
Y = sp.Symbol("K.y", real=True)
BOX = {X: (Fraction(-1), Fraction(1)), Y: (Fraction(-1), Fraction(1))}


def _ob(id_, goal, bound, region=(), needs=frozenset()):
    return Obligation(id_, "local", (X, Y), BOX, tuple(region), goal, Fraction(bound), needs=needs,
                      meta={"delta": "1e-4"})


BATTERY = {  # id -> (obligation, truth)
    "square_nonneg": (_ob("square_nonneg", -X * X, 0), True),          # x*x >= 0: a trap for delta-complete solvers
    "square_le_1": (_ob("square_le_1", X * X + Y * Y, Fraction(21, 10)), True),
    "square_le_half": (_ob("square_le_half", X * X, Fraction(1, 2)), False),
    "band_decrease": (_ob("band_decrease", X * Y, Fraction(1, 2),
                          [Constraint(X * X + Y * Y, Fraction(1, 4), Fraction(1))]), True),
    "band_refuted": (_ob("band_refuted", X * Y, Fraction(49, 100),
                         [Constraint(X * X + Y * Y, Fraction(1, 4), Fraction(1))]), False),
    "tanh_le_1": (_ob("tanh_le_1", sp.tanh(X), Fraction(1), needs=frozenset({"tanh"})), True),
    "tanh_refuted": (_ob("tanh_refuted", sp.tanh(X), Fraction(1, 2), needs=frozenset({"tanh"})), False),
}


@pytest.fixture(scope="module")
def battery_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("battery")
    emit_obligations([ob for ob, _ in BATTERY.values()], out)
    return out


@pytest.mark.parametrize("runner_name", [pytest.param(r.name, marks=pytest.mark.slow if r.name == "cvc5" else ())
                                         for r in all_runners()])
def test_known_answer_battery(runner_name, battery_dir):
    runner = get_runner(runner_name)
    if not runner.available():
        pytest.skip(f"{runner_name} not available")
    for id_, (ob, truth) in BATTERY.items():
        timeout = 5 if "tanh" in ob.needs else 20  # transcendental cases may legitimately end UNKNOWN/TIMEOUT
        ans = runner.run(battery_dir / runner.dialect / f"{id_}.smt2", timeout=timeout)
        if truth:
            # a true claim is never refuted; delta-complete solvers may answer delta-sat (x*x >= 0)
            assert ans.kind != REFUTED, (id_, ans)
            if not runner.delta_complete and "tanh" not in ob.needs:
                assert ans.kind == PROVED, (id_, ans)
        else:
            assert ans.kind != PROVED, (id_, ans)
            if ans.kind == REFUTED and ans.exact:  # the model is a genuine counterexample
                pt = {v: sp.Rational(Fraction(ans.point[str(v)])) for v in ob.variables if str(v) in ans.point}
                assert sp.sympify(ob.goal).subs(pt) > ob.bound
            if "tanh" not in ob.needs and not runner.delta_complete:
                assert ans.kind == REFUTED, (id_, ans)
        if runner_name == "z3" and "tanh" in ob.needs and not truth:
            assert ans.kind in (UNKNOWN, TIMEOUT)  # declared tanh: a sat is never reported as a refutation


def test_missing_file_is_an_error(tmp_path):
    for runner in available_runners():
        assert runner.run(tmp_path / "missing.smt2", timeout=5).kind == ERROR


def test_timeout_bounds_the_run(battery_dir):
    runner = get_runner("cvc5")
    if not runner.available():
        pytest.skip("cvc5 not available")
    ans = runner.run(battery_dir / "cvc5" / "tanh_le_1.smt2", timeout=1)
    assert ans.kind in (PROVED, TIMEOUT, UNKNOWN)
    assert ans.seconds < 1 + 5 + 1  # solver limit, then the hard kill of the child process


def test_check_smt_cli(battery_dir, capsys, monkeypatch, tmp_path):
    if not get_runner("z3").available():
        pytest.skip("z3 not available")
    sub = tmp_path / "ok" / "z3"
    sub.mkdir(parents=True)
    for id_ in ("square_nonneg", "band_decrease"):
        (sub / f"{id_}.smt2").write_bytes((battery_dir / "z3" / f"{id_}.smt2").read_bytes())
    assert main(["check-smt", str(tmp_path / "ok"), "--solver", "z3", "--timeout", "20"]) == 0
    out = capsys.readouterr().out
    assert "z3/square_nonneg.smt2" in out and "PROVED" in out and "2/2 proved" in out
    assert main(["check-smt", str(battery_dir), "--solver", "z3", "--timeout", "20"]) == 1  # refuted ones
    capsys.readouterr()
    monkeypatch.setenv("CVNL_DREAL", str(tmp_path / "no-such-dreal"))
    assert main(["check-smt", str(battery_dir), "--solver", "dreal"]) == 4
    err = capsys.readouterr().err
    assert "E401" in err and "CVNL_DREAL" in err
    assert main(["check-smt", str(tmp_path / "nowhere")]) == 3


def test_registry_order():
    assert [r.name for r in all_runners()] == ["dreal", "z3", "cvc5"]
    assert all(r.available() for r in available_runners())
