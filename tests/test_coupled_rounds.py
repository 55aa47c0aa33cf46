"""Coupling-aware training rounds (train/coupled.py): the neighbours' boxes from a certificate, the
coupling-aware scripts (couplings printed from the model, the boxes read from a file), and the rounds
on toy2 (a 2-D and a 1-D subsystem, not Van der Pol)."""
from __future__ import annotations

import hashlib
import importlib.util
import json
from dataclasses import replace
from fractions import Fraction

import pytest
import torch

from cvnl_lang.compiler.backends.training.emit import render_script
from cvnl_lang.compiler.backends.training.presets import resolve
from cvnl_lang.train import coupled
from train_helpers import TINY, toy2_neural


def _certificate(boxes, domains):
    # the chain's first iteration bounds the certified sets; a later one the smaller sets inside them
    inner = {n: {v: ["0", "0"] for v in bx} for n, bx in boxes.items()}
    return {"steps": [{"name": "reach(neural)", "ok": True, "chosen": True, "source_boxes": [boxes, inner]}],
            "model": {"subsystems": [{"name": n, "states": [{"name": s, "lo": lo, "hi": hi} for s, (lo, hi) in d.items()]}
                                     for n, d in domains.items()]}}


def test_neighbour_boxes_take_the_certified_sets_grow_and_clip():
    domains = {"A": {"x": ("-2", "2"), "y": ("-2", "2")}, "B": {"z": ("-1", "1")}}
    boxes = {"A": {"A.x": ["-3/2", "1"], "A.y": ["-1/4", "1/2"]}, "B": {"B.z": ["-9/10", "1/2"]}}
    cert = _certificate(boxes, domains)
    assert coupled.neighbour_boxes(cert) == {"A": {"lower": [-1.5, -0.25], "upper": [1.0, 0.5]},
                                             "B": {"lower": [-0.9], "upper": [0.5]}}
    grown = coupled.neighbour_boxes(cert, Fraction(3, 2))
    assert grown["A"] == {"lower": [-2.0, -0.375], "upper": [1.5, 0.75]}  # -2.25 clipped to the domain
    assert grown["B"] == {"lower": [-1.0], "upper": [0.75]}
    assert coupled.neighbour_boxes({"steps": [{"ok": False, "source_boxes": [boxes]}], "model": cert["model"]}) == {}


def _module(path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_coupling_script_prints_the_models_couplings_and_takes_each_terms_worst_case(tmp_path):
    ir = toy2_neural()
    sub = ir.subsystem("B")
    settings = resolve(TINY)
    script = tmp_path / "B.py"
    script.write_text(render_script(ir, sub, ["B"], "0" * 64, settings, couplings=True))
    mod = _module(script)
    assert [(c[0], c[1]) for c in mod.COUPLINGS] == [("A", 0)]
    # toy2's coupling into B: 0.05 z x_A
    x = torch.tensor([[0.5], [-0.8]])
    s = torch.tensor([[1.0, 0.0], [-2.0, 1.0]])
    assert torch.allclose(mod.coupling_0(x[:, None, :], s[None]), 0.05 * x * s[None, :, 0])
    couplings = tmp_path / "c.json"
    couplings.write_text(json.dumps({"sources": {"A": {"lower": [-1, -0.5], "upper": [2, 0.5]}}, "random": 3}))
    samples = mod.load_coupling_samples(str(couplings))["A"]
    assert samples.shape == (4 + 1 + 3, 2)
    assert {tuple(r) for r in samples[:4].tolist()} == {(-1, -0.5), (-1, 0.5), (2, -0.5), (2, 0.5)}
    assert bool((samples[:, 0] >= -1).all() and (samples[:, 0] <= 2).all())
    mod.COUPLING_SAMPLES.update({"A": samples})
    grad = torch.tensor([[2.0], [-1.0]])
    brute = torch.stack([(grad[:, 0] * 0.05 * x[:, 0] * a) for a in samples[:, 0]], dim=1).max(dim=1).values
    assert torch.allclose(mod.coupling_sup(x, grad), brute)
    # the extremes of a linear term are at the box's corners: x_A = 2 or -1
    assert torch.allclose(brute, torch.tensor([2 * 0.05 * 0.5 * 2, -1 * 0.05 * -0.8 * 2]))
    # an isolated script refuses --couplings
    plain = tmp_path / "plain.py"
    plain.write_text(render_script(ir, sub, ["B"], "0" * 64, settings))
    assert _module(plain).COUPLINGS == []


@pytest.mark.slow
def test_rounds_on_toy2_each_round_from_the_last_with_its_own_certificate(tmp_path):
    from cvnl_lang.train.runner import train_all
    from cvnl_lang.verify.run.job import verify_model
    ir = toy2_neural()
    model = tmp_path / "toy2.json"
    model.write_text(ir.dumps())
    out = tmp_path / "run"
    train_all(ir, out, jobs=2, progress=False)

    def verify(weights_dir):
        return verify_model(model, out, weights=weights_dir, plots=False, estimates=False, ir=ir,
                            console=None).exit_code

    assert verify(out / "weights") in (0, 2)
    history, best = coupled.run_rounds(ir, out, rounds=2, weights=out / "weights", jobs=2, verify=verify,
                                       options={"epochs": 2, "lbfgs_steps": 5}, progress=False)
    assert history[0].round == 0 and 1 <= len(history) <= 3
    assert best.area == max(r.area for r in history if r.result == best.result)
    summary = json.loads((out / "rounds" / "summary.json").read_text())
    assert [r["round"] for r in summary["rounds"]] == [r.round for r in history] and summary["final"] == best.round
    for r in history[1:]:
        round_dir = out / "rounds" / str(r.round)
        cert = json.loads((round_dir / "certificate.json").read_text())
        assert cert["result"] == r.result  # each round's certificate, kept beside its nets
        start = out / "rounds" / str(r.round - 1) / "weights"
        for name in ("A", "B"):
            meta = json.loads((round_dir / "weights" / f"{name}.json").read_text())
            couplings = round_dir / "couplings" / f"{name}.json"
            assert meta["couplings"] == {"file": f"{name}.json",
                                         "sha256": hashlib.sha256(couplings.read_bytes()).hexdigest()}
            assert meta["init"]["sha256"] == hashlib.sha256((start / f"{name}.pt").read_bytes()).hexdigest()
            sources = json.loads(couplings.read_text())["sources"]
            assert list(sources) == [{"A": "B", "B": "A"}[name]]


def test_a_model_without_couplings_has_no_rounds(tmp_path):
    ir = replace(toy2_neural(), couplings=())
    jobs = coupled.plan_round(ir, tmp_path, 1, tmp_path, {"A": {"lower": [-1, -1], "upper": [1, 1]},
                                                          "B": {"lower": [-1], "upper": [1]}}, coupled.ROUND_SETTINGS)
    assert jobs == []


_PENDULUMS = """\
network two_pendulums {
  subsystem P1 { state th in [-2, 2]; state w in [-3, 3]; der th = w; der w = -9 * sin(th) - 0.8 * w }
  subsystem P2 { state th in [-2, 2]; state w in [-3, 3]; der th = w; der w = -7 * sin(th) - 0.6 * w }
  coupling P1 <- P2: der w += 0.1 * (P2.th - P1.th)
  coupling P2 <- P1: der w += 0.1 * (P1.th - P2.th)
  lyapunov quadratic { Q = identity }
  lyapunov neural { hidden = [8]; ROUNDS }
}
"""


def _pendulums(tmp_path, rounds_text: str):
    from cvnl_lang.semantics import load_model
    path = tmp_path / "pend.net"
    path.write_text(_PENDULUMS.replace("ROUNDS", rounds_text))
    return load_model(path)


def test_the_model_declares_its_rounds_and_round_0_trains_as_without_them(tmp_path):
    from cvnl_lang.compiler.backends.training.emit import plan_jobs
    plain = _pendulums(tmp_path, "activation = tanh")
    declared = _pendulums(tmp_path, "coupling_rounds = 3")
    assert coupled.declared_rounds(plain) == 0 and coupled.declared_rounds(declared) == 3
    # the option drives `cvnlc run` only: round 0's training jobs (and their hashes) are unchanged
    assert [job[:2] for job in plan_jobs(plain)] == [job[:2] for job in plan_jobs(declared)]


@pytest.mark.parametrize("text, message", [("coupling_rounds = 21", "at most 20"),
                                           ("coupling_rounds = 1.5", "must be an integer"),
                                           ("coupling_rounds = -1", "at least 0")])
def test_bad_rounds_are_diagnosed_at_their_text(tmp_path, text, message):
    from cvnl_lang.diagnostics import ModelError
    with pytest.raises(ModelError) as err:
        _pendulums(tmp_path, text)
    d = err.value.diagnostics[0]
    assert d.code == "E305" and message in d.message and d.span.line == 7


def test_cvnlc_run_takes_the_models_rounds_unless_told(tmp_path, capsys):
    import argparse

    from cvnl_lang.cli import main
    from cvnl_lang.commands import run as run_command
    from cvnl_lang.exit_codes import EXIT_MODEL
    ir = _pendulums(tmp_path, "coupling_rounds = 2")
    assert run_command._rounds(argparse.Namespace(coupling_rounds=None, weights=None), ir) == 2
    assert run_command._rounds(argparse.Namespace(coupling_rounds=0, weights=None), ir) == 0
    # nets given with --weights are certified as they are, unless rounds are asked for
    assert run_command._rounds(argparse.Namespace(coupling_rounds=None, weights="nets"), ir) == 0
    assert "coupling_rounds = 2 are skipped" in capsys.readouterr().err
    assert run_command._rounds(argparse.Namespace(coupling_rounds=1, weights="nets"), ir) == 1
    assert main(["run", str(tmp_path / "pend.net"), "-o", str(tmp_path / "o"), "--coupling-rounds", "-1"]) == EXIT_MODEL
    assert "between 0 and 20" in capsys.readouterr().err and not (tmp_path / "o").exists()


def _round(k, area, neural, result="certified"):
    return coupled.RoundResult(k, area, result, 0, None, neural_area=neural)


def test_rounds_go_on_while_the_area_or_the_nets_own_area_grows():
    # the quadratic region (33.8) stays the larger one while the nets' own region grows: go on
    assert coupled.go_on([_round(0, 33.8, 29.9), _round(1, 33.8, 31.3)], 0.01)
    # neither grows by 1%
    assert not coupled.go_on([_round(0, 33.8, 29.9), _round(1, 33.8, 31.3), _round(2, 33.8, 31.4)], 0.01)
    # the area grows (the nets are the region)
    assert coupled.go_on([_round(0, 78.7, 78.7), _round(1, 103.3, 103.3)], 0.01)
    # an uncertified round ends the rounds; so does a round with no neural reach at all
    assert not coupled.go_on([_round(0, 10.0, 5.0), _round(1, 12.0, 12.0, result="unknown")], 0.01)
    assert not coupled.go_on([_round(0, 10.0, 0.0), _round(1, 10.0, 0.0)], 0.01)
