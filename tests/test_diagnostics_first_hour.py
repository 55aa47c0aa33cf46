"""Issue 26, item 6: one diagnostic per mistake in a loop, "did you mean" for states and subsystems,
and `cvnlc check` reporting a subsystem whose linearisation is not Hurwitz (E250, exit 3).

The networks are small Duffing rings and 2-D/1-D linear networks, not Van der Pol."""
from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from cvnl_lang.cli import main
from cvnl_lang.diagnostics import Diagnostic, Instance, Span, did_you_mean, merge_instances
from cvnl_lang.exit_codes import EXIT_MODEL, EXIT_OK
from cvnl_lang.semantics import check_model

DUFFING = """\
template Duff(k) {
  state x1 in [-1, 1]
  state x2 in [-1, 1]
  der x1 = x2
  der x2 = -k * x1 - x1^3 - x2
}
"""
RING = DUFFING + """\
network duffing_ring {
  param ring = [[1, 2], [2, 3], [3, 4], [4, 1]]
  for i in 1..4: subsystem D[i] = Duff(k = 1)
  for (i, j) in ring: coupling D[i] <- D[j]: %s
}
"""
COUPLING_LINE = 10  # the `for (i, j) in ring: coupling ...` line of RING


def _write(tmp_path: Path, text: str, name: str = "m.net") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _errors(path: Path) -> list[Diagnostic]:
    system, diags = check_model(path)
    errors = [d for d in diags if d.severity == "error"]
    assert (system is None) == bool(errors)
    return errors


def _run(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


# ---------------------------------------------------------------- one diagnostic per location
def test_a_typo_in_a_loops_coupling_is_one_diagnostic_listing_the_instances(tmp_path):
    path = _write(tmp_path, RING % "der x2 += 0.1 * D[j].xx")
    errors = _errors(path)
    assert len(errors) == 1
    d = errors[0]
    assert d.code == "E202" and (d.span.line, d.span.col) == (COUPLING_LINE, 62)
    assert "in 4 instances: D1 <- D2, D2 <- D3, D3 <- D4, D4 <- D1" in d.notes[-1]
    assert d.hint == "its states: x1, x2"
    rc, _, err = _run(["check", str(path)])
    assert rc == EXIT_MODEL
    assert err.count("error[E202]") == 1 and err.rstrip().endswith("1 error")


def test_a_typo_in_a_template_used_by_a_loop_is_one_diagnostic_in_natural_order(tmp_path):
    # eleven instances: D2 sorts before D10, and the list is cut after ten names
    text = DUFFING.replace("- x2\n", "- x2 + gama\n") + """\
network big_ring {
  for i in 1..11: subsystem D[i] = Duff(k = 1)
}
"""
    errors = _errors(_write(tmp_path, text))
    assert len(errors) == 1
    d = errors[0]
    assert d.code == "E101" and (d.span.line, d.span.col) == (5, 34)
    assert d.notes[-1] == "in 11 instances: D1, D2, D3, D4, D5, D6, D7, D8, D9, D10 and 1 more"


def test_one_failing_loop_iteration_names_the_iteration(tmp_path):
    text = DUFFING + """\
network short_list {
  param k = [1, 2, 3]
  for i in 1..3: subsystem D[i] = Duff(k = k[i + 1])
}
"""
    errors = _errors(_write(tmp_path, text))
    assert [(d.code, d.notes[-1]) for d in errors] == [("E208", "in loop instance i = 3")]


def test_two_mistakes_of_one_instance_at_one_location_stay_two(tmp_path):
    # the coupling template adds a term into x1 and one into x2, both nonzero at the origin: both are
    # reported at the `coupling ... = Offset(...)` line, from the same instance D1 <- D2
    text = """\
coupling template Offset(k) {
  der x1 += k + source.x1
  der x2 += 2 * k + source.x2
}
network offsets {
  for i in 1..3: subsystem D[i] { state x1 in [-1, 1]; state x2 in [-1, 1]; der x1 = -x1; der x2 = -x2 }
  coupling D1 <- D2 = Offset(k = 0.1)
  for i in 2..3: coupling D[i] <- D1: der x2 += 0.5
}
"""
    errors = _errors(_write(tmp_path, text))
    assert [(d.code, d.span.line) for d in errors] == [("E205", 7), ("E205", 7), ("E205", 8)]
    assert {"into x1" in errors[0].message, "into x2" in errors[1].message} == {True}
    assert errors[2].notes[-1].startswith("in 2 instances: D2 <- D1, D3 <- D1")


def test_merge_keeps_apart_what_differs_beyond_numbers_and_repeats_in_one_instance():
    span = Span("m.net", 3, 5, 3, 9)
    same = [Diagnostic("E202", f"subsystem D{k} has no state `q`", span, instance=Instance(f"D{k}", True))
            for k in (10, 2, 1)]
    other = Diagnostic("E202", "subsystem D1 has no state `r`", span, instance=Instance("D1", True))
    twice = [Diagnostic("E205", f"term into x{k}", span, instance=Instance("A <- B")) for k in (1, 2)]
    merged = merge_instances(same + [other] + twice)
    assert [d.code for d in merged] == ["E202", "E202", "E205", "E205"]
    q = next(d for d in merged if "`q`" in d.message)
    assert q.message == "subsystem D1 has no state `q`"
    assert q.notes == ("in 3 instances: D1, D2, D10 (the message above is for D1)",)
    assert next(d for d in merged if "`r`" in d.message).notes == ("in loop instance D1",)
    assert all(d.instance is None for d in merged)


# ---------------------------------------------------------------- did you mean
def test_a_typo_in_a_couplings_target_state_gets_a_suggestion(tmp_path):
    errors = _errors(_write(tmp_path, RING % "der xx2 += 0.1 * D[j].x1"))
    assert len(errors) == 1
    assert errors[0].code == "E202" and errors[0].hint == "did you mean `x2`?"
    assert errors[0].notes[-1] == ("in 4 instances: D1 <- D2, D2 <- D3, D3 <- D4, D4 <- D1 "
                                   "(the message above is for D1 <- D2)")
    assert errors[0].message == "subsystem D1 has no state `xx2`"


def test_a_typo_in_an_equations_state_gets_a_suggestion(tmp_path):
    text = "network one {\n  subsystem A { state speed in [-1, 1]; der sped = -speed }\n}\n"
    missing, typo = _errors(_write(tmp_path, text))  # in source order
    assert typo.code == "E202" and typo.hint == "did you mean `speed`?"
    assert missing.code == "E203"  # and `speed` has no equation


@pytest.mark.parametrize("coupling, hint", [
    ("coupling D1 <- d2: der x2 += 0.1 * d2.x1", "did you mean `D2`?"),        # case only
    ("coupling Dd3 <- D2: der x2 += 0.1 * D2.x1", "did you mean `D3`?"),
    ("coupling D1 <- D2: der x2 += 0.1 * D22.x1", "did you mean `D2`?"),        # in a term
    ("coupling D1 <- Pump: der x2 += 0.1 * D2.x1", "subsystems: D1, D2, D3, D4"),  # nothing close
])
def test_an_unknown_subsystem_gets_the_closest_name_or_the_list(tmp_path, coupling, hint):
    text = DUFFING + "network n {\n  for i in 1..4: subsystem D[i] = Duff(k = 1)\n  " + coupling + "\n}\n"
    (d,) = _errors(_write(tmp_path, text))
    assert d.code == "E101" and d.hint == hint


def test_the_list_of_subsystems_is_cut_sensibly():
    names = [f"S{k}" for k in range(1, 31)]
    assert did_you_mean("Pump", names, "subsystems") == \
        "subsystems: S1, S2, S3, S4, S5, S6, S7, S8, S9, S10 and 20 more"
    assert did_you_mean("Pump", [], "subsystems") is None


def test_an_unknown_subsystem_in_a_lyapunov_target_gets_a_suggestion(tmp_path):
    text = DUFFING + "network n {\n  for i in 1..2: subsystem D[i] = Duff(k = 1)\n" \
                     "  lyapunov quadratic for D[3] { Q = identity }\n}\n"
    (d,) = _errors(_write(tmp_path, text))
    assert d.code == "E101" and d.hint == "subsystems: D1, D2"


# ---------------------------------------------------------------- check: E250
SADDLE = """\
network saddle {
  subsystem A {
    state x in [-1, 1]
    state y in [-1, 1]
    der x = x + y
    der y = -y
  }
  subsystem B { state z in [-1, 1]; der z = -z - z^3 }
  coupling B <- A: der z += 0.1 * A.x * B.z
}
"""


def test_check_reports_a_subsystem_that_is_not_hurwitz(tmp_path):
    path = _write(tmp_path, SADDLE)
    rc, out, err = _run(["check", str(path)])
    assert rc == EXIT_MODEL == 3
    assert f"{path}:2:3: error[E250]: the linearisation A = Df(0) of subsystem A is not Hurwitz" in err
    assert "eigenvalues of A (float): 1, -1" in err
    assert "ok" not in out and err.rstrip().endswith("1 error")
    rc, out, _ = _run(["check", "--json", str(path)])
    got = json.loads(out)
    assert rc == 3 and got["network"] == "saddle"
    assert [(d["code"], d["line"], d["col"]) for d in got["diagnostics"]] == [("E250", 2, 3)]


def test_check_and_verify_decide_hurwitz_the_same_way(tmp_path):
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.diagnostics import ModelError
    from cvnl_lang.semantics import load_model

    path = _write(tmp_path, SADDLE)
    with pytest.raises(ModelError) as e:
        derive(load_model(path))
    assert [(d.code, d.span.line, d.span.col) for d in e.value.diagnostics] == [("E250", 2, 3)]


def test_check_passes_the_hurwitz_network(tmp_path):
    path = _write(tmp_path, SADDLE.replace("der x = x + y", "der x = -x + y"))
    rc, out, err = _run(["check", str(path)])
    assert rc == EXIT_OK, err
    assert "ok: network saddle, 2 subsystems, 3 states, 1 couplings" in out


def test_check_rejects_a_centre_on_the_imaginary_axis_as_verify_does(tmp_path):
    # eigenvalues ±i w: stable but not exponentially stable; derive.py rejects it (E250), so check does
    text = """\
template Osc(w) {
  state p in [-1, 1]
  state q in [-1, 1]
  der p = w * q
  der q = -w * p - p^2 * q
}
network centres {
  for i in 1..3: subsystem C[i] = Osc(w = i)
}
"""
    rc, _, err = _run(["check", str(_write(tmp_path, text))])
    assert rc == 3
    assert err.count("error[E250]") == 1 and "in 3 instances: C1, C2, C3" in err
    assert "lies on the imaginary axis" in err


def test_check_imports_no_sympy_when_the_front_end_fails(tmp_path):
    bad = _write(tmp_path, SADDLE.replace("der y = -y", "der y = -yy"))
    code = ("import sys; from cvnl_lang.cli import main; rc = main(['check', sys.argv[1]]); "
            "print(rc, 'sympy' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code, str(bad)], capture_output=True, text=True, timeout=120)
    assert proc.stdout.split() == ["3", "False"], proc.stderr
    assert "E250" not in proc.stderr and "error[E101]" in proc.stderr
