"""The shipped examples: they check, lower to the hand-built IR of tests/ir_fixtures.py, compile
deterministically, and `cvnlc check` is fast."""
from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cvnl_lang.cli import main
from cvnl_lang.compiler.ir import SystemIR
from cvnl_lang.semantics import load_model
from tests import ir_fixtures

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples").rglob("*.net"))


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def test_the_required_examples_exist():
    names = {p.relative_to(ROOT / "examples").as_posix() for p in EXAMPLES}
    assert {"vdp10/vdp10_d3.net", "vdp10/vdp10_d4.net", "toy/toy2.net", "power3/power3.net"} <= names


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.name)
def test_every_example_checks_and_has_a_header_comment(example):
    rc, out, err = _run(["check", str(example)])
    assert rc == 0, err
    assert example.read_text(encoding="utf-8").startswith("#")


@pytest.mark.parametrize("density,couplings", [(3, 19), (4, 25)])
def test_vdp10_check_json_counts(density, couplings):
    rc, out, err = _run(["check", "--json", str(ROOT / f"examples/vdp10/vdp10_d{density}.net")])
    assert rc == 0
    obj = json.loads(out)
    assert obj["network"] == f"vdp10_d{density}"
    assert len(obj["subsystems"]) == 10
    assert sum(len(s["states"]) for s in obj["subsystems"]) == 20
    assert len(obj["couplings"]) == couplings
    assert obj["diagnostics"] == []
    assert obj["steps"] == ["local", "reach(quadratic)", "reach(neural)"]
    assert obj["subsystems"][0] == {"name": "S1", "template": "VanDerPol", "params": {"mu": "1.25"},
                                    "states": [{"name": "x1", "lo": "-2.5", "hi": "2.5"},
                                               {"name": "x2", "lo": "-5.5", "hi": "5.5"}]}
    assert {"target": "S1", "source": "S9" if density == 3 else "S2", "states": ["x2"]} in obj["couplings"]
    assert [ly["kind"] for ly in obj["lyapunov"]] == ["quadratic", "neural"]


@pytest.mark.parametrize("density", [3, 4])
def test_vdp10_lowers_to_the_fixture_ir(density):
    got = load_model(ROOT / f"examples/vdp10/vdp10_d{density}.net").to_json(with_spans=False)
    want = ir_fixtures.vdp10(density).to_json(with_spans=False)
    assert got["network"] == want["network"]
    assert got["subsystems"] == want["subsystems"]
    assert got["couplings"] == want["couplings"]
    assert got["strategy"] == want["strategy"]
    # the neural settings are the fixture's plus the recognised form of psi and the declared rounds
    q, n = got["lyapunov"]
    assert q == want["lyapunov"][0]
    expected_neural = json.loads(json.dumps(want["lyapunov"][1]))
    expected_neural["settings"]["zubov"]["psi_kind"] = "alpha_one_plus_W"
    expected_neural["settings"]["coupling_rounds"] = 2
    assert n == expected_neural


def test_toy2_lowers_to_the_fixture_ir():
    got = load_model(ROOT / "examples/toy/toy2.net").to_json(with_spans=False)
    want = ir_fixtures.toy2().to_json(with_spans=False)
    for key in ("network", "subsystems", "couplings", "lyapunov"):
        assert got[key] == want[key], key
    assert got["strategy"]["steps"] == ["local", "reach(quadratic)"]


def test_power3_is_three_linearly_stable_swing_machines_with_sinusoidal_couplings():
    sp = pytest.importorskip("sympy")
    from cvnl_lang.compiler.symbolic import subsystem_field, subsystem_symbols, to_sympy

    system = load_model(ROOT / "examples/power3/power3.net")
    assert [s.name for s in system.subsystems] == ["G1", "G2", "G3"]
    for s in system.subsystems:
        x = subsystem_symbols(s)
        f = subsystem_field(s)
        assert f.subs({v: 0 for v in x}) == sp.zeros(2, 1)
        eig = f.jacobian(x).subs({v: 0 for v in x}).eigenvals()
        assert all(sp.re(ev) < 0 for ev in eig)
    assert len(system.couplings) == 6
    for c in system.couplings:
        g = to_sympy(c.expr)
        assert g.has(sp.sin) and c.state == "omega"
        assert g.subs({v: 0 for v in g.free_symbols}) == 0


def test_compile_writes_deterministic_ir_json(tmp_path):
    src = ROOT / "examples/vdp10/vdp10_d3.net"
    for d in ("a", "b"):
        assert _run(["compile", str(src), "-o", str(tmp_path / d)])[0] == 0
    a, b = (tmp_path / d / "ir.json" for d in ("a", "b"))
    assert a.read_bytes() == b.read_bytes()
    ir = SystemIR.loads(a.read_text())
    assert ir.dumps() == a.read_text()
    assert ir == load_model(src)  # spans included
    assert not list(tmp_path.glob("a/*.tmp"))


def test_compile_accepts_and_stores_levels(tmp_path):
    lv = tmp_path / "LEVELS.json"
    lv.write_text('{"S1": {"quadratic": {"local": "0.2243", "roa": ["0.2243", 1.9588]}}}')
    rc, _, err = _run(["compile", str(ROOT / "examples/vdp10/vdp10_d3.net"), "-o", str(tmp_path / "o"),
                       "--levels", str(lv)])
    assert rc == 0, err
    ir = json.loads((tmp_path / "o/ir.json").read_text())
    assert ir["strategy"]["levels"] == {"S1": {"quadratic": {"local": "0.2243", "roa": ["0.2243", "1.9588"]}}}
    lv.write_text('{"S11": {"quadratic": {"local": "0.2"}}}')
    rc, _, err = _run(["compile", str(ROOT / "examples/vdp10/vdp10_d3.net"), "-o", str(tmp_path / "p"),
                       "--levels", str(lv)])
    assert rc == 3 and "E307" in err and not (tmp_path / "p/ir.json").exists()


@pytest.mark.slow
def test_check_in_a_fresh_process_is_fast_and_imports_no_sympy_or_torch():
    """The front end costs well under a second of CPU (start-up included) and imports no sympy;
    `cvnlc check` adds the linearisation of each subsystem (E250), which imports sympy but never
    torch, and stays within two seconds of CPU. Wall time is only bounded loosely: the test
    machine's cores are shared, so wall time measures the neighbours."""
    import resource

    front_end = ("import sys; from cvnl_lang.semantics import check_model; s, d = check_model(sys.argv[1]); "
                 "print(int(s is None), 'sympy' in sys.modules, 'torch' in sys.modules)")
    check = ("import sys; from cvnl_lang.cli import main; rc = main(['check', sys.argv[1]]); "
             "print(rc, 'sympy' in sys.modules, 'torch' in sys.modules)")
    for ex in EXAMPLES:
        # a fault-on model is never linearised (its origin is no equilibrium): its check needs no sympy
        linearised = "True" if "system = fault_on" not in ex.read_text() else "False"
        for code, sympy_expected, cpu_limit in ((front_end, "False", 1.0), (check, linearised, 2.0)):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-c", code, str(ex)], capture_output=True, text=True, cwd=ROOT)
            wall = time.perf_counter() - t0
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
            rc, has_sympy, has_torch = r.stdout.splitlines()[-1].split()
            assert rc == "0", r.stderr
            assert has_sympy == sympy_expected and has_torch == "False"
            assert cpu < cpu_limit, (ex.name, cpu)
            assert wall < 10.0, (ex.name, wall)
