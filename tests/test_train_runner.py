"""`cvnlc train`: parallel runs, skip by hash, retrain on change, CLI exit codes."""
from __future__ import annotations

import json

import pytest

from cvnl_lang.cli import main
from cvnl_lang.train.runner import train_all
from cvnl_lang.train.weights import read_meta, weights_for_subsystems
from train_helpers import toy2_neural

pytestmark = pytest.mark.slow


def test_train_all_then_skip_then_retrain(tmp_path):
    ir = toy2_neural()
    log: list = []
    paths = train_all(ir, tmp_path, jobs=2, progress=False, log=log)
    assert sorted(paths) == ["A", "B"] and all(p.is_file() for p in paths.values())
    assert sorted(e["job"] for e in log if e["event"] == "done") == ["A", "B"]
    first = {s: read_meta(p)["hash"] for s, p in paths.items()}
    stamps = {s: p.stat().st_mtime_ns for s, p in paths.items()}
    # Unchanged model: nothing runs.
    log2: list = []
    assert train_all(ir, tmp_path, jobs=2, progress=False, log=log2) == paths
    assert sorted(e["job"] for e in log2 if e["event"] == "skipped") == ["A", "B"]
    assert not [e for e in log2 if e["event"] in ("epoch", "done")]
    assert {s: p.stat().st_mtime_ns for s, p in paths.items()} == stamps
    # An override is another job: both retrain, and the metadata says why.
    log3: list = []
    train_all(ir, tmp_path, jobs=2, overrides={"epochs": 1}, progress=False, log=log3)
    assert sorted(e["job"] for e in log3 if e["event"] == "done") == ["A", "B"]
    assert all(read_meta(p)["hash"] != first[s] for s, p in paths.items())
    # The trained weights load with the declared architecture for every subsystem.
    got = weights_for_subsystems(ir, tmp_path / "weights")
    assert got["B"][0][0].shape == (8, 1)


def test_cli_train_compiled_dir_and_errors(tmp_path, capsys):
    ir = toy2_neural()
    d = tmp_path / "compiled"
    d.mkdir()
    (d / "ir.json").write_text(ir.dumps())
    rc = main(["train", str(d), "-o", str(tmp_path / "out"), "--jobs", "1", "--epochs", "1", "--no-progress", "--json"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert set(json.loads(out)) == {"A", "B"}
    assert (tmp_path / "out" / "train" / "manifest.json").is_file()
    assert main(["train", str(tmp_path / "missing")]) == 3
    assert main(["train", str(tmp_path)]) == 3  # a directory without ir.json
    assert "without ir.json" in capsys.readouterr().err
    assert main(["train", str(d), "--epochs", "0"]) == 3


def test_a_failing_script_is_a_diagnostic(tmp_path):
    from dataclasses import replace

    import pytest

    from cvnl_lang.compiler.ir import Bin, Num, Var
    from cvnl_lang.diagnostics import ModelError
    ir = toy2_neural()
    b = ir.subsystem("B")
    shifted = replace(b, equations={"z": Bin("+", Var("B", "z"), Num("1"))})  # z' = z + 1: no equilibrium at 0
    ir = replace(ir, subsystems=(ir.subsystem("A"), shifted))
    with pytest.raises(ModelError) as e:
        train_all(ir, tmp_path, jobs=2, progress=False)
    d = e.value.diagnostics
    assert [x.code for x in d] == ["E330"] and "training B failed" in d[0].message
    assert any("not an equilibrium" in n for n in d[0].notes)
    assert (tmp_path / "weights" / "A.pt").is_file()  # the other job still finished
