"""Training-script emission: sharing by content hash, determinism, golden script, printer, settings."""
from __future__ import annotations

import ast
import json
import math
import random
from dataclasses import replace
from pathlib import Path

import pytest

from cvnl_lang.compiler.backends.training.emit import emit_training_scripts, plan_jobs
from cvnl_lang.compiler.backends.training.presets import PRESETS, resolve
from cvnl_lang.compiler.backends.training.torch_printer import TorchPrinter, number_text
from cvnl_lang.compiler.ir import Bin, Call, Neg, Num, Pow, StateIR, SubsystemIR, Var
from cvnl_lang.diagnostics import ModelError
from ir_fixtures import NEURAL_2x30, vdp10
from train_helpers import toy2_neural

GOLDEN = Path(__file__).parent / "golden" / "train"


def test_vdp10_d3_gives_8_scripts_for_10_subsystems(tmp_path):
    jobs = emit_training_scripts(vdp10(3), tmp_path)
    assert len(jobs) == 8
    assert sorted(s for j in jobs for s in j.subsystems) == sorted(f"S{i}" for i in range(1, 11))
    shared = {tuple(j.subsystems) for j in jobs if len(j.subsystems) > 1}
    assert shared == {("S4", "S9"), ("S5", "S6")}  # mu = 1.7 and mu = 0.81 twice
    assert len({j.hash for j in jobs}) == 8
    scripts = sorted(p.name for p in (tmp_path / "train").glob("*.py"))
    assert scripts == sorted(f"{j.name}.py" for j in jobs)
    manifest = json.loads((tmp_path / "train" / "manifest.json").read_text())
    assert manifest["subsystems"]["S6"] == "S5" and manifest["subsystems"]["S9"] == "S4"
    assert [j["hash"] for j in manifest["jobs"]] == [j.hash for j in jobs]


def test_different_mu_or_settings_or_box_split_a_group():
    ir = vdp10(3)
    base = {j[0]: j[1] for j in plan_jobs(ir)}
    # Same equations but a different box must not share weights.
    s6 = ir.subsystem("S6")
    s6_box = replace(s6, states=(StateIR("x1", "-2", "2"), s6.states[1]))
    ir2 = replace(ir, subsystems=tuple(s6_box if s.name == "S6" else s for s in ir.subsystems))
    assert len(plan_jobs(ir2)) == 9
    # Overrides change every hash (a smoke run is not the real run).
    smoke = {j[0]: j[1] for j in plan_jobs(ir, overrides={"epochs": 1})}
    assert all(smoke[k] != base[k] for k in base)
    # The preset changes the hash too.
    paper = {j[0]: j[1] for j in plan_jobs(ir, preset="paper")}
    assert all(paper[k] != base[k] for k in base)


def test_emission_is_deterministic(tmp_path):
    emit_training_scripts(vdp10(3), tmp_path / "a")
    emit_training_scripts(vdp10(3), tmp_path / "b")
    for p in sorted((tmp_path / "a" / "train").iterdir()):
        assert p.read_bytes() == (tmp_path / "b" / "train" / p.name).read_bytes(), p.name


def test_golden_script_S5(tmp_path, request):
    emit_training_scripts(vdp10(3), tmp_path)
    text = (tmp_path / "train" / "S5.py").read_text()
    golden = GOLDEN / "vdp10_d3_S5.py"
    if request.config.getoption("--update-golden"):
        golden.parent.mkdir(parents=True, exist_ok=True)
        golden.write_text(text)
    assert golden.is_file(), "golden file missing: run pytest --update-golden and review the diff"
    assert text == golden.read_text(), "script changed: review, then regenerate with --update-golden"


def test_script_is_valid_python_with_the_dynamics_written_out(tmp_path):
    emit_training_scripts(vdp10(3), tmp_path)
    text = (tmp_path / "train" / "S2.py").read_text()
    ast.parse(text)
    assert "dx2 = x1 - 2.4 * (1 - x1**2) * x2" in text
    assert "Needs: torch and numpy" in text
    assert "'collocation': 32768" in text  # fast preset by default


def _eval_printed(sub, expr, values):
    import torch
    code = TorchPrinter(sub).print(expr)
    env = {"torch": torch, "math": math, **{name: torch.tensor(v, dtype=torch.float64) for name, v in values.items()}}
    return float(eval(code, env)), code  # our own generated code, not user text


def test_printer_precedence_matches_sympy():
    from cvnl_lang.compiler.symbolic import to_sympy, state_symbol
    sub = SubsystemIR("S", None, {}, (StateIR("a", "-1", "1"), StateIR("b", "-1", "1")), {})
    a, b = Var("S", "a"), Var("S", "b")
    rng = random.Random(1)
    leaves = [a, b, Num("2"), Num("0.5"), Num("-1.25"), Num("3/4")]

    def gen(depth):
        if depth == 0 or rng.random() < 0.25:
            return rng.choice(leaves)
        k = rng.randrange(5)
        if k == 0:
            return Neg(gen(depth - 1))
        if k == 1:
            return Pow(gen(depth - 1), rng.choice([Num("2"), Num("3")]))
        if k == 2:
            return Call(rng.choice(["sin", "cos", "tanh"]), (gen(depth - 1),))
        return Bin(rng.choice("+-*/"), gen(depth - 1), gen(depth - 1))

    point = {"a": 0.37, "b": -0.81}
    subs = {state_symbol("S", "a"): point["a"], state_symbol("S", "b"): point["b"]}
    checked = 0
    for _ in range(300):
        e = gen(4)
        want = complex(to_sympy(e).evalf(subs=subs))
        if abs(want.imag) > 0 or not math.isfinite(want.real) or abs(want.real) > 1e8:
            continue
        got, code = _eval_printed(sub, e, point)
        assert got == pytest.approx(want.real, rel=1e-9, abs=1e-12), code
        checked += 1
    assert checked > 150


def test_printer_numbers_and_foreign_variables():
    assert number_text(Num("1.25")) == "1.25"
    assert number_text(Num("+2")) == "2"
    assert number_text(Num("3/4")) == "3/4"
    assert number_text(Num("6/3")) == "2"
    with pytest.raises(ModelError) as e:
        number_text(Num("__import__('os')"))
    assert e.value.diagnostics[0].code == "E309"
    sub = SubsystemIR("S", None, {}, (StateIR("a", "-1", "1"),), {})
    with pytest.raises(ModelError) as e:
        TorchPrinter(sub).print(Var("T", "a"))
    assert e.value.diagnostics[0].code == "E212"


def test_unsafe_state_names_get_neutral_locals(tmp_path):
    ir = toy2_neural()
    a = ir.subsystem("A")
    renamed = SubsystemIR("A", None, {}, (StateIR("torch", "-2", "2"), StateIR("y", "-2", "2")),
                          {"torch": Var("A", "y"), "y": Neg(Var("A", "torch"))})
    ir = replace(ir, subsystems=(renamed,) + ir.subsystems[1:], couplings=())
    emit_training_scripts(ir, tmp_path)
    text = (tmp_path / "train" / "A.py").read_text()
    assert "state_0 = x[:, 0]  # A.torch" in text
    ast.parse(text)


def test_settings_resolution():
    paper = resolve(NEURAL_2x30, preset="paper")
    assert paper["training"]["collocation"] == 300000 and paper["training"]["batch"] == 32
    assert paper["training"]["epochs"] == 20 and paper["training"]["sampling"] == "fixed"
    fast = resolve(NEURAL_2x30)
    assert fast["preset"] == "fast" and fast["training"]["collocation"] == PRESETS["fast"]["collocation"]
    assert set(fast["ignored"]) == {"collocation", "data", "epochs", "lr", "batch"}
    assert resolve(NEURAL_2x30, overrides={"epochs": 1})["training"]["epochs"] == 1
    # restarts: 2 in the fast preset, 1 in the paper's; a model's `restarts` applies to both
    assert fast["training"]["restarts"] == 2 and paper["training"]["restarts"] == 1
    three = {**NEURAL_2x30, "training": {**NEURAL_2x30["training"], "restarts": 3}}
    assert resolve(three)["training"]["restarts"] == 3 and "restarts" not in resolve(three)["ignored"]
    for bad, code in [({"preset": "slow"}, "E316"), ({"activation": "relu"}, "E313"),
                      ({"hidden": [0]}, "E312"), ({"training": {"colocation": 5}}, "E311"),
                      ({"zubov": {"psi": "W**2"}}, "E314")]:
        with pytest.raises(ModelError) as e:
            resolve({**NEURAL_2x30, **bad})
        assert e.value.diagnostics[0].code == code


def test_no_neural_candidate_no_scripts(tmp_path):
    assert emit_training_scripts(vdp10(3, neural=None), tmp_path) == []
    assert json.loads((tmp_path / "train" / "manifest.json").read_text())["jobs"] == []


def test_parsed_example_gives_the_fixture_jobs():
    semantics = pytest.importorskip("cvnl_lang.semantics")
    if not hasattr(semantics, "load_model"):
        pytest.skip("front end not available")
    example = Path(__file__).resolve().parents[1] / "examples" / "vdp10" / "vdp10_d3.net"
    parsed = plan_jobs(semantics.load_model(example))
    fixture = plan_jobs(vdp10(3))
    assert [(n, h, s) for n, h, s, _ in parsed] == [(n, h, s) for n, h, s, _ in fixture]
