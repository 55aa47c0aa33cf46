"""Must-show: the paper's isolated quadratic levels (table1.md) -> local.<S> and quad_roa.<S> files for all ten
subsystems in all three dialects; z3 and cvc5 parse them; z3 proves quad_roa for S1-S3 at 0.99 c2 and refutes it
at 1.05 c2 (an independent check of our formulas against the paper's numbers); a finished-run record gives every
kind, with 19 local_gain and 19 gain files for vdp10_d3."""
from __future__ import annotations

from fractions import Fraction

import pytest

from cvnl_lang.compiler.backends.smtlib import emit_for_levels, emit_for_run, obligation_to_smt
from cvnl_lang.compiler.passes import obligations as O
from cvnl_lang.compiler.passes.candidates import quadratic_candidate
from cvnl_lang.compiler.passes.derive import derive
from cvnl_lang.diagnostics import ModelError
from cvnl_lang.verify.runners import PROVED, REFUTED, get_runner
from ir_fixtures import vdp10

# isolated quadratic levels (c1, c2) per subsystem, as in the paper's reference table (table1.md)
PAPER_LEVELS = [(0.2243, 1.9588), (0.0994, 1.3662), (0.1272, 1.4986), (0.1519, 1.6161), (0.3882, 2.7266),
                (0.3882, 2.7266), (0.5399, 3.4313), (0.1086, 1.4100), (0.1519, 1.6161), (0.1306, 1.5143)]
LEVELS = {f"S{i + 1}": {"quadratic": {"local": c1, "roa": [c1, c2]}} for i, (c1, c2) in enumerate(PAPER_LEVELS)}


@pytest.fixture(scope="module")
def vdp():
    ir = vdp10(3)
    return ir, derive(ir)


@pytest.fixture(scope="module")
def emitted(vdp, tmp_path_factory):
    ir, der = vdp
    out = tmp_path_factory.mktemp("levels")
    return out, emit_for_levels(ir, der, LEVELS, out)


def test_all_subsystems_all_dialects(emitted):
    out, paths = emitted
    for d in ("dreal", "z3", "cvc5"):
        names = {p.name for p in (out / d).iterdir()}
        for i in range(1, 11):
            assert f"local.S{i}.smt2" in names and f"quad_roa.S{i}.smt2" in names
        text = (out / d / "local.S1.smt2").read_text()
        assert "; kind: local" in text and "0.2243" in text


def test_every_z3_file_parses_in_z3(emitted):
    z3 = pytest.importorskip("z3")
    out, _ = emitted
    files = sorted((out / "z3").glob("*.smt2"))
    assert len(files) >= 20
    for f in files:
        assert len(z3.parse_smt2_file(str(f))) > 0


def test_every_cvc5_file_parses_in_cvc5(emitted):
    cvc5 = pytest.importorskip("cvc5")
    out, _ = emitted
    files = sorted((out / "cvc5").glob("*.smt2"))
    assert len(files) >= 20
    for f in files:
        tm = cvc5.TermManager()
        s = cvc5.Solver(tm)
        sm = cvc5.SymbolManager(tm)
        p = cvc5.InputParser(s, sm)
        p.setFileInput(cvc5.InputLanguage.SMT_LIB_2_6, str(f))
        n = 0
        while True:
            cmd = p.nextCommand()  # raises on a parse error
            if cmd.isNull() or cmd.getCommandName() == "check-sat":
                break
            cmd.invoke(s, sm)
            n += 1
        assert n > 5


@pytest.mark.slow
@pytest.mark.parametrize("k", [0, 1, 2])
def test_z3_proves_at_0_99_c2_and_refutes_at_1_05_c2(vdp, tmp_path, k):
    runner = get_runner("z3")
    if not runner.available():
        pytest.skip("z3 not installed")
    ir, der = vdp
    name = f"S{k + 1}"
    c1, c2 = PAPER_LEVELS[k]
    q = quadratic_candidate(der, name)
    results = {}
    for scale in (Fraction(99, 100), Fraction(105, 100)):
        ob = O.roa(ir, der, q, c1, O.exact(c2) * scale, ir.strategy.margin)
        f = tmp_path / f"{scale.numerator}.smt2"
        f.write_text(obligation_to_smt(ob, "z3"))
        results[scale] = runner.run(f, timeout=120)  # a few seconds of CPU; generous for shared machines
    assert results[Fraction(99, 100)].kind == PROVED
    bad = results[Fraction(105, 100)]
    assert bad.kind == REFUTED
    # the counterexample is genuine: exact evaluation violates the claim inside the band
    import sympy as sp
    ob = O.roa(ir, der, q, c1, O.exact(c2) * Fraction(105, 100), ir.strategy.margin)
    pt = {v: sp.Rational(Fraction(bad.point[str(v)])) for v in ob.variables}
    assert ob.region[0].lo <= ob.region[0].expr.subs(pt) <= ob.region[0].hi
    assert ob.goal.subs(pt) > ob.bound


def test_bad_levels_are_diagnostics(vdp, tmp_path):
    ir, der = vdp
    with pytest.raises(ModelError) as e:
        emit_for_levels(ir, der, {"S11": {"quadratic": {"local": 0.1}}}, tmp_path)
    assert e.value.diagnostics[0].code == "E360"
    with pytest.raises(ModelError):
        emit_for_levels(ir, der, {"S1": {"quadratic": {"roa": [2, 1]}}}, tmp_path)
    with pytest.raises(ModelError):
        emit_for_levels(ir, der, {"S1": {"quadratic": {"local": "abc"}}}, tmp_path)


def test_finished_run_record_gives_every_kind(vdp, tmp_path):
    """A hand-made record (not certified numbers): checks the file set that `cvnlc emit-smt` writes."""
    ir, der = vdp
    names = [f"S{i}" for i in range(1, 11)]
    c = {n: 0.0859 * PAPER_LEVELS[i][0] for i, n in enumerate(names)}
    v = {n: 0.781 * PAPER_LEVELS[i][1] for i, n in enumerate(names)}
    pairs = [f"{t}.{s}" for (t, s) in der.couplings]
    record = {"local": {"levels": c, "r": {**{n: 0.3 for n in names}, **{p: 0.05 for p in pairs}}},
              "quadratic": [{"c": c, "v": v, "gains": {p: 0.02 for p in pairs}}]}
    paths = emit_for_run(ir, der, record, tmp_path, dialects=("z3",))
    by_kind = {}
    for p in paths:
        by_kind.setdefault(p.name.split(".")[0], []).append(p)
    assert len(by_kind["local"]) == 10 and len(by_kind["local_gain"]) == 19
    assert len(by_kind["gain"]) == 19 and len(by_kind["reach"]) == 10 and len(by_kind["reach_direct"]) == 10
    assert len(by_kind["box"]) == 80  # local stage and reach step: 4 faces per subsystem each
    assert (tmp_path / "local" / "z3" / "local_gain.S1.S9.smt2").is_file()
    assert (tmp_path / "quadratic_1" / "z3" / "gain.S1.S9.smt2").is_file()


def test_compile_outputs_on_the_parsed_example(tmp_path):
    """The real front end's IR for examples/vdp10/vdp10_d3.net gives the same files as the hand-built fixture."""
    from pathlib import Path

    from cvnl_lang.compiler.backends.smtlib.levels import compile_outputs
    example = Path(__file__).resolve().parents[1] / "examples" / "vdp10" / "vdp10_d3.net"
    try:
        from cvnl_lang.semantics import load_model
        ir = load_model(str(example))
    except (ImportError, OSError) as e:
        pytest.skip(f"front end not available: {e}")
    paths = compile_outputs(ir, tmp_path / "real", LEVELS, with_source=False)
    assert (tmp_path / "real" / "derivation.json") in paths
    fixture_paths = compile_outputs(vdp10(3), tmp_path / "fixture", LEVELS, with_source=False)
    assert len(paths) == len(fixture_paths) == 1 + 3 * 60
    for p in fixture_paths[1:]:
        rel = p.relative_to(tmp_path / "fixture")
        assert (tmp_path / "real" / rel).read_bytes() == p.read_bytes(), rel
