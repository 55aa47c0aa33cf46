"""Every static check: the code, line and column of its diagnostic (cases in tests/lang_cases/).

Each case file starts with `# expect: CODE@LINE:COL ...` (or CODE@FILE:LINE:COL for a diagnostic
in another file); the checker must report exactly those errors."""
from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

import pytest

from cvnl_lang.cli import main
from cvnl_lang.diagnostics import ModelError
from cvnl_lang.semantics import check_model, load_model

CASES = Path(__file__).parent / "lang_cases"
EXPECT = re.compile(r"^# expect:(.*)$")


def _cases():
    out = []
    for p in sorted(CASES.rglob("*.net")):
        first = p.read_text(encoding="utf-8").splitlines()[:1]
        if first and EXPECT.match(first[0]):
            out.append(p)
    return out


def _expected(p: Path) -> set[tuple[str, str, int, int]]:
    items = EXPECT.match(p.read_text(encoding="utf-8").splitlines()[0]).group(1).split()
    out = set()
    for it in items:
        code, where = it.split("@")
        parts = where.split(":")
        fname = parts[0] if len(parts) == 3 else p.name
        out.add((code, fname, int(parts[-2]), int(parts[-1])))
    return out


@pytest.mark.parametrize("case", _cases(), ids=lambda p: str(p.relative_to(CASES)))
def test_case_reports_exactly_the_expected_diagnostics(case):
    system, diags = check_model(case)
    got = {(d.code, Path(d.span.path).name, d.span.line, d.span.col) for d in diags
           if d.severity == "error" and d.span}
    assert got == _expected(case)
    assert (system is None) == bool(got)


def test_case_files_cover_every_static_check_of_the_issue():
    codes = {c for p in _cases() for c, *_ in _expected(p)}
    # unknown names, duplicates, arity, third subsystem, undeclared state, missing equation,
    # f(0) != 0, G(0,0) != 0, empty domain, origin excluded, Q size, Q not PD, step prerequisites,
    # import cycle, syntax errors
    for code in ("E101", "E102", "E105", "E201", "E202", "E203", "E204", "E205", "E206", "E207",
                 "E301", "E302", "E304", "E104", "E001", "E002", "E003",
                 # and the others: unknown module/file, unknown function, function arity, index range,
                 # type errors, self-coupling, division by zero, cross-subsystem equation, settings,
                 # steps, polynomial candidates, unknown candidate kind
                 "E103", "E106", "E107", "E208", "E209", "E210", "E211", "E212", "E305", "E306", "E308",
                 "E310",
                 # limits: a name too long, numbers out of range, exponents and degrees too large,
                 # lowered expressions too deep
                 "E007", "E214", "E215"):
        assert code in codes, code


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def test_rendered_diagnostic_has_location_source_line_and_caret():
    rc, out, err = _run(["check", str(CASES / "unknown_names.net")])
    assert rc == 3
    lines = err.splitlines()
    i = next(k for k, l in enumerate(lines) if "error[E101]: unknown name `gamma`" in l)
    assert lines[i].startswith(f"{CASES / 'unknown_names.net'}:8:18: error[E101]")
    assert lines[i + 1].endswith("der x = -x + gamma * x")
    assert lines[i + 2] == "       | " + " " * 17 + "^^^^^"
    assert "did you mean `VanDerPol`?" in err
    assert err.rstrip().endswith("4 errors")
    assert "Traceback" not in err


def test_all_errors_of_a_stage_are_reported_together():
    with pytest.raises(ModelError) as e:
        load_model(CASES / "duplicates.net")
    assert len(e.value.diagnostics) == 3


def test_check_json_on_error_prints_one_object_with_diagnostics():
    rc, out, err = _run(["check", "--json", str(CASES / "coupling_refs.net")])
    assert rc == 3
    obj = json.loads(out)
    assert obj["network"] is None and obj["subsystems"] == []
    assert [(d["code"], d["line"], d["col"]) for d in obj["diagnostics"]] == [
        ("E201", 7, 35), ("E202", 8, 24), ("E202", 9, 35), ("E210", 10, 3)]
    assert all(d["severity"] == "error" and d["path"].endswith("coupling_refs.net") for d in obj["diagnostics"])


def test_origin_residual_is_shown():
    _, diags = check_model(CASES / "origin.net")
    msgs = {d.code + ":" + d.message for d in diags}
    assert any("E204" in m and "A.x is 0.5 at the origin" in m for m in msgs)
    assert any("E205" in m and "is 0.2 at the origin" in m for m in msgs)


def test_import_of_python_code_is_a_diagnostic_not_code_run(tmp_path, monkeypatch):
    marker = tmp_path / "pwned"
    model = tmp_path / "evil.net"
    model.write_text('network evil {\n  subsystem A {\n    state x in [-1, 1]\n'
                     f'    der x = -x + __import__("os").system("touch {marker}")\n  }}\n}}\n')
    rc, out, err = _run(["check", str(model)])
    assert rc == 3 and "E002" in err and not marker.exists()
    # without the string: an unknown function, still only a diagnostic
    model.write_text("network evil { subsystem A { state x in [-1, 1]; der x = -x + __import__(x) } }\n")
    rc, out, err = _run(["check", str(model)])
    assert rc == 3 and "E106" in err and "__import__" in err


def _write_npz(path: Path, arrays: dict[str, tuple[int, ...]]) -> None:
    np = pytest.importorskip("numpy")
    np.savez(path, **{k: np.zeros(s) for k, s in arrays.items()})


def _weights_model(tmp_path: Path, wpath: str, extra: str = "") -> Path:
    m = tmp_path / "w.net"
    m.write_text("import oscillators\nnetwork w {\n  for i in 1..2: subsystem S[i] = VanDerPol(mu = 1)\n"
                 f'  lyapunov weights {{ path = "{wpath}"{extra} }}\n}}\n')
    return m


def test_weights_of_the_right_shape_are_accepted(tmp_path):
    for name in ("S1", "S2"):
        _write_npz(tmp_path / f"{name}.npz", {"W0": (30, 2), "b0": (30,), "W1": (30, 30), "b1": (30,),
                                               "W2": (1, 30), "b2": (1,)})
    system = load_model(_weights_model(tmp_path, "{name}.npz", "; hidden = [30, 30]"))
    ws = [ly for ly in system.lyapunov if ly.kind == "weights"]
    assert [ly.subsystems for ly in ws] == [("S1",), ("S2",)]
    assert ws[0].settings["format"] == "npz" and ws[0].settings["path"] == str((tmp_path / "S1.npz").resolve())


def test_weights_of_the_wrong_shape_are_E303_at_the_path(tmp_path):
    _write_npz(tmp_path / "net.npz", {"W0": (30, 3), "b0": (30,), "W1": (1, 30), "b1": (1,)})
    _, diags = check_model(_weights_model(tmp_path, "net.npz"))
    assert [(d.code, d.span.line, d.span.col) for d in diags] == [("E303", 4, 29)] * 2  # S1 and S2
    assert "takes 3 inputs, the subsystem has 2 states" in diags[0].message
    _write_npz(tmp_path / "net.npz", {"W0": (30, 2), "W1": (1, 20)})
    _, diags = check_model(_weights_model(tmp_path, "net.npz"))
    assert diags[0].code == "E303" and "do not chain" in diags[0].message
    _, diags = check_model(_weights_model(tmp_path, "missing.npz"))
    assert diags[0].code == "E303" and "not found" in diags[0].message


def test_levels_file_is_validated(tmp_path):
    lv = tmp_path / "LEVELS.json"
    lv.write_text(json.dumps({"S1": {"quadratic": {"local": 0.2243, "roa": [0.2243, "1.9588"]}},
                              "S9": {"quadratic": {"local": "0.1"}}}))
    m = tmp_path / "l.net"
    m.write_text("import oscillators\nnetwork l {\n  for i in 1..2: subsystem S[i] = VanDerPol(mu = 1)\n"
                 "  lyapunov quadratic { Q = identity }\n"
                 '  verify { steps = [reach(quadratic)]; levels = "LEVELS.json" }\n}\n')
    _, diags = check_model(m)
    assert [(d.code, d.span.line) for d in diags] == [("E307", 5)]
    assert "unknown subsystem 'S9'" in diags[0].message
    lv.write_text(json.dumps({"S1": {"quadratic": {"local": 0.2243, "roa": [0.2243, "1.9588"]}}}))
    system = load_model(m)
    # JSON numbers keep their exact text; the fixed levels make `local` unnecessary
    assert system.strategy.levels == {"S1": {"quadratic": {"local": "0.2243", "roa": ["0.2243", "1.9588"]}}}


def test_deep_nesting_is_a_diagnostic_not_a_crash(tmp_path):
    deep = tmp_path / "deep.net"
    deep.write_text("network d { subsystem A { state x in [-1, 1]; der x = " + "-" * 3000 + "x } }\n")
    rc, out, err = _run(["check", str(deep)])
    assert rc == 3 and "E005" in err and "internal error" not in err
    assert _run(["fmt", str(deep)])[0] == 3
    long_sum = tmp_path / "sum.net"
    long_sum.write_text("network s { subsystem A { state x in [-1, 1]; der x = -x + sum(k in 1..2000: 0 * x) } }\n")
    assert _run(["check", str(long_sum)])[0] == 0  # balanced internally: no recursion limit hit


def test_origin_check_falls_back_to_sympy_only_when_exact_evaluation_cannot_decide(tmp_path):
    pytest.importorskip("sympy")
    m = tmp_path / "o.net"
    m.write_text("network o {\n  subsystem A { state x in [-1, 1]; der x = -x + cos(1) - cos(1) }\n"
                 "  subsystem B { state y in [-1, 1]; der y = -y + sin(1) }\n}\n")
    _, diags = check_model(m)
    assert [(d.code, d.span.line) for d in diags] == [("E204", 3)]
    assert "sin(1)" in diags[0].message
