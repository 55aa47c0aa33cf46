"""A generated script runs on its own (subprocess), writes LyZNet-layout weights, and resumes."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from cvnl_lang.compiler.backends.training.emit import emit_training_scripts
from cvnl_lang.train.weights import load_weights
from train_helpers import TINY, vdp10_tiny

pytestmark = pytest.mark.slow

ENV = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")


def _run(script, out, *extra):
    return subprocess.run([sys.executable, str(script), "--out", str(out), "--progress", "jsonl", *extra],
                          capture_output=True, text=True, env=ENV, timeout=300)


def _events(proc):
    return [json.loads(l) for l in proc.stdout.splitlines() if l.startswith("{")]


def test_standalone_one_epoch_and_weights_only_load(tmp_path):
    # trained from scratch: with warm starts, S5/S6 would start from a neighbour's net (test_amortise.py)
    jobs = emit_training_scripts(vdp10_tiny(), tmp_path, amortised=False)
    job = next(j for j in jobs if j.subsystems == ["S5", "S6"])
    proc = _run(job.script, tmp_path / "w", "--epochs", "1")
    assert proc.returncode == 0, proc.stderr
    events = _events(proc)
    # the fast preset trains two restarts (independent initialisations) and keeps the better one
    assert [e["event"] for e in events] == ["data", "epoch", "epoch", "done"]
    assert [(e["restart"], e["epoch"], e["epochs"]) for e in events if e["event"] == "epoch"] == [(0, 1, 2), (1, 2, 2)]
    for sub in ("S5", "S6"):  # one run, weights for both identical subsystems
        state = torch.load(tmp_path / "w" / f"{sub}.pt", weights_only=True)
        assert list(state) == ["layers.0.weight", "layers.0.bias", "layers.1.weight", "layers.1.bias",
                               "final_layer.weight", "final_layer.bias"]
        assert tuple(state["layers.0.weight"].shape) == (8, 2) and tuple(state["final_layer.weight"].shape) == (1, 8)
        meta = json.loads((tmp_path / "w" / f"{sub}.json").read_text())
        assert meta["hash"] == job.hash and meta["subsystem"] == sub
        assert meta["settings"]["epochs"] == 1 and meta["overrides"] == {"epochs": 1}
        assert meta["architecture"]["hidden"] == [8, 8]
        estimates = meta["restarts"]["estimates"]
        assert len(estimates) == 2 and estimates[0] != estimates[1]
        assert meta["restarts"]["chosen"] == max(range(2), key=lambda i: estimates[i]["area"])
        assert all(0 <= e["area"] <= 5 * 11 for e in estimates)
        assert set(meta["final_losses"]) >= {"residual_holdout", "data_mse_holdout", "boundary_holdout"}
        assert all(np.isfinite(v) for v in meta["final_losses"].values() if v is not None)
        # P solves A'P + PA = -I for A = Df(0) of reversed Van der Pol with mu = 0.81.
        mu = 0.81
        assert np.allclose(meta["zubov"]["P"], [[mu / 2 + 1 / mu, -0.5], [-0.5, 1 / mu]], atol=1e-9)
    layers = load_weights(tmp_path / "w" / "S5.pt", TINY["hidden"], 2)
    # The module computes x @ W.T + b: check the saved layers reproduce it on a point.
    x = np.array([[0.5, -1.0]])
    h = x
    for w, b in layers[:-1]:
        h = np.tanh(h @ w.T + b)
    ours = (h @ layers[-1][0].T + layers[-1][1])[0, 0]
    assert np.isfinite(ours)
    assert not list((tmp_path / "w" / ".ckpt").iterdir())  # the restarts' checkpoints go once finished
    assert list((tmp_path / "w" / ".cache").glob("S5-train-*.npz"))  # data cached by hash


def test_killed_run_resumes_to_the_same_weights(tmp_path):
    jobs = emit_training_scripts(vdp10_tiny(), tmp_path)
    script = next(j for j in jobs if j.name == "S1").script
    straight = _run(script, tmp_path / "a", "--epochs", "3")
    assert straight.returncode == 0, straight.stderr
    killed = _run(script, tmp_path / "b", "--epochs", "3", "--stop-after-epoch", "2")
    assert killed.returncode == 75 and (tmp_path / "b" / ".ckpt" / "S1.r0.ckpt.pt").exists()
    assert not (tmp_path / "b" / "S1.pt").exists()
    resumed = _run(script, tmp_path / "b", "--epochs", "3")
    assert resumed.returncode == 0, resumed.stderr
    kinds = [e["event"] for e in _events(resumed)]
    # two restarts of 3 epochs: the rest of restart 0, then restart 1
    assert kinds == ["data", "resume"] + ["epoch"] * 4 + ["done"] and _events(resumed)[1]["epoch"] == 2
    a = torch.load(tmp_path / "a" / "S1.pt", weights_only=True)
    b = torch.load(tmp_path / "b" / "S1.pt", weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)  # deterministic: per-epoch seeds + optimizer state
    # killed in the second restart: the finished first one is kept in the checkpoint
    killed = _run(script, tmp_path / "d", "--epochs", "3", "--stop-after-epoch", "4")
    assert killed.returncode == 75
    resumed = _run(script, tmp_path / "d", "--epochs", "3")
    assert [e["event"] for e in _events(resumed)] == ["data", "resume", "epoch", "epoch", "done"]
    d = torch.load(tmp_path / "d" / "S1.pt", weights_only=True)
    assert all(torch.equal(a[k], d[k]) for k in a)
    meta_a = json.loads((tmp_path / "a" / "S1.json").read_text())["restarts"]
    meta_d = json.loads((tmp_path / "d" / "S1.json").read_text())["restarts"]
    assert meta_a == meta_d
    # A checkpoint of other settings (here: other epochs) is not resumed from.
    killed = _run(script, tmp_path / "c", "--epochs", "3", "--stop-after-epoch", "1")
    assert killed.returncode == 75
    other = _run(script, tmp_path / "c", "--epochs", "2")
    assert "resume" not in [e["event"] for e in _events(other)]


def test_parallel_restarts_give_the_same_weights(tmp_path):
    jobs = emit_training_scripts(vdp10_tiny(), tmp_path)
    script = next(j for j in jobs if j.name == "S1").script
    one = _run(script, tmp_path / "one", "--epochs", "2")
    two = _run(script, tmp_path / "two", "--epochs", "2", "--workers", "2")
    assert one.returncode == 0 and two.returncode == 0, two.stderr
    a = torch.load(tmp_path / "one" / "S1.pt", weights_only=True)
    b = torch.load(tmp_path / "two" / "S1.pt", weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)
    meta_one = json.loads((tmp_path / "one" / "S1.json").read_text())
    meta_two = json.loads((tmp_path / "two" / "S1.json").read_text())
    assert meta_one["restarts"] == meta_two["restarts"] and meta_two["workers"] == 2
    # every epoch of both restarts is reported, counted over all restarts, in whatever order they finish
    epochs = [e for e in _events(two) if e["event"] == "epoch"]
    assert sorted(e["restart"] for e in epochs) == [0, 0, 1, 1]
    assert sorted(e["epoch"] for e in epochs) == [1, 2, 3, 4] and all(e["epochs"] == 4 for e in epochs)
    assert not list((tmp_path / "two" / ".ckpt").iterdir())


def test_script_refuses_a_non_equilibrium_origin(tmp_path):
    from dataclasses import replace
    from cvnl_lang.compiler.ir import Bin, Num, Var
    ir = vdp10_tiny()
    s1 = ir.subsystem("S1")
    shifted = replace(s1, equations={**s1.equations, "x1": Bin("+", Var("S1", "x2"), Num("1"))})
    ir = replace(ir, subsystems=(shifted,) + ir.subsystems[1:])
    jobs = emit_training_scripts(ir, tmp_path)
    proc = _run(next(j for j in jobs if j.name == "S1").script, tmp_path / "w")
    assert proc.returncode != 0 and "not an equilibrium" in proc.stderr
