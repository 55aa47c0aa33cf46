"""`cvnlc emit-smt RUN_DIR` on a hand-made finished run (ir.json, bounds.json, weights/*.npz): every kind."""
from __future__ import annotations

import json

import numpy as np

from cvnl_lang.cli import main
from ir_fixtures import toy2


def _weights(path, n_in, seed):
    rng = np.random.default_rng(seed)
    np.savez(path, W0=rng.normal(size=(3, n_in)), b0=rng.normal(size=3) * 0.1, W1=rng.normal(size=(1, 3)),
             b1=np.array([0.02]))


def test_emit_smt_writes_every_kind(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "weights").mkdir(parents=True)
    (run / "ir.json").write_text(toy2().dumps())
    _weights(run / "weights" / "A.npz", 2, 0)
    _weights(run / "weights" / "B.npz", 1, 1)
    record = {"isolated": {"A": {"quadratic": {"local": "0.1", "roa": ["0.1", "1"]}, "neural": {"roa": ["0.3", "0.9"]}},
                           "B": {"quadratic": {"roa": ["0.05", "0.4"]}, "neural": {"roa": ["0.2", "0.5"]}}},
              "local": {"levels": {"A": "0.1", "B": "0.05"}, "r": {"A": "0.3", "B": "0.2", "A.B": "0.1", "B.A": "0.1"}},
              "quadratic": [{"c": {"A": "0.1", "B": "0.05"}, "v": {"A": "1", "B": "0.4"},
                             "gains": {"A.B": "0.05", "B.A": "0.02"}}],
              "neural_incl": {"A": ["0.3", "1"], "B": ["0.2", "0.4"]},
              "neural": [{"c": {"A": "0.3", "B": "0.2"}, "v": {"A": "0.9", "B": "0.5"},
                          "gains": {"A.B": "0.05", "B.A": "0.02"}}]}
    (run / "bounds.json").write_text(json.dumps(record))
    assert main(["emit-smt", str(run), "--no-source"]) == 0
    kinds = {p.name.split(".")[0] for p in (run / "smt" / "paper").rglob("*.smt2")}
    assert kinds == {"local", "local_gain", "box", "gain", "reach", "reach_direct", "neural_incl", "nonempty",
                     "quad_roa", "neural_roa"}
    for stage in ("isolated", "local", "quadratic_1", "neural_incl", "neural_1"):
        for d in ("dreal", "z3", "cvc5"):
            assert any((run / "smt" / "paper" / stage / d).glob("*.smt2")), (stage, d)
    assert "V_A.grad0" in (run / "smt" / "paper" / "neural_1" / "dreal" / "reach.A.smt2").read_text()
    capsys.readouterr()
    assert main(["emit-smt", str(tmp_path / "nothing")]) == 3
    assert "E403" in capsys.readouterr().err
