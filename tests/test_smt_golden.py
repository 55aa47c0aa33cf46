"""Golden SMT-LIB files for the two-subsystem toy (every kind, three dialects), byte-identical across runs.
Regenerate with ``pytest tests/test_smt_golden.py --update-golden`` and review the diff."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from cvnl_lang.compiler.backends.smtlib import emit_obligations
from cvnl_lang.compiler.passes import obligations as O
from cvnl_lang.compiler.passes.candidates import neural_candidate, quadratic_candidate
from cvnl_lang.compiler.passes.derive import derive
from ir_fixtures import toy2

GOLDEN = Path(__file__).parent / "golden" / "smt"
ROOT = Path(__file__).resolve().parents[1]


def toy_obligations():
    ir = toy2()
    der = derive(ir)
    qa, qb = quadratic_candidate(der, "A"), quadratic_candidate(der, "B")
    # fixed, hand-written weights (0.1 and 0.3 have long exact binary expansions: they test exact printing)
    na = neural_candidate(der, "A", [(np.array([[0.5, -0.25], [0.1, 0.75], [-1.0, 0.3]]), np.array([0.0, 0.1, -0.2])),
                                     (np.array([[1.0, -0.5, 0.25]]), np.array([0.05]))])
    eps = ir.strategy.margin
    obs = [O.local_isolated(ir, der, "A", "0.5", eps), O.local_isolated(ir, der, "B", "0.3", eps),
           O.local_gain(ir, der, "A", "B", "0.5", "0.3", "0.2"), O.local_gain(ir, der, "B", "A", "0.3", "0.5", "0.2"),
           O.roa(ir, der, qa, "0.5", "2", eps), O.roa(ir, der, qb, "0.3", "0.45", eps),
           *O.box(ir, der, qb, "0.45"),
           O.roa(ir, der, na, "0.2", "0.8", eps), *O.box(ir, der, na, "0.8"),
           O.nonempty(ir, der, na, "0.2", point=["0", "0"]), O.neural_incl(ir, der, na, "0.8", "2"),
           O.gain(ir, der, na, qb, "0.8", "0.45", "0.05"), O.gain(ir, der, qb, na, "0.45", "0.8", "0.02"),
           O.reach(ir, der, na, "0.2", "0.8", "0.05", eps),
           O.reach_direct(ir, der, na, {"B": qb}, "0.2", "0.8", {"B": "0.45"}, eps)]
    return obs


def _emit(out: Path) -> list[Path]:
    return emit_obligations(toy_obligations(), out, with_source=False)


def test_golden_toy_files(tmp_path, request):
    paths = _emit(tmp_path)
    assert len(paths) == 3 * 19
    if request.config.getoption("--update-golden"):
        if GOLDEN.exists():
            shutil.rmtree(GOLDEN)
        shutil.copytree(tmp_path, GOLDEN)
    produced = sorted(p.relative_to(tmp_path) for p in paths)
    golden = sorted(p.relative_to(GOLDEN) for p in GOLDEN.rglob("*.smt2"))
    assert produced == golden, "file set differs from the golden set (run with --update-golden to review)"
    for rel in produced:
        assert (tmp_path / rel).read_bytes() == (GOLDEN / rel).read_bytes(), f"{rel} differs from golden"


def test_byte_identical_in_a_fresh_process(tmp_path):
    a = tmp_path / "a"
    _emit(a)
    b = tmp_path / "b"
    code = ("import sys; sys.path.insert(0, 'tests'); from pathlib import Path; "
            "from test_smt_golden import _emit; _emit(Path(sys.argv[1]))")
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    subprocess.run([sys.executable, "-c", code, str(b)], cwd=ROOT, env=env, check=True, timeout=120)
    for p in sorted(a.rglob("*.smt2")):
        assert p.read_bytes() == (b / p.relative_to(a)).read_bytes(), p.name


def test_golden_files_parse_in_z3_and_cvc5():
    """Every kind, neural macros included, is accepted by the solvers' own parsers."""
    import pytest
    z3 = pytest.importorskip("z3")
    cvc5 = pytest.importorskip("cvc5")
    for f in sorted((GOLDEN / "z3").glob("*.smt2")):
        assert len(z3.parse_smt2_file(str(f))) > 0, f.name
    for f in sorted((GOLDEN / "cvc5").glob("*.smt2")):
        tm = cvc5.TermManager()
        s, sm = cvc5.Solver(tm), cvc5.SymbolManager(tm)
        p = cvc5.InputParser(s, sm)
        p.setFileInput(cvc5.InputLanguage.SMT_LIB_2_6, str(f))
        while True:
            cmd = p.nextCommand()
            if cmd.isNull() or cmd.getCommandName() == "check-sat":
                break
            cmd.invoke(s, sm)
