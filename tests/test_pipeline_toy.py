"""End to end on the two-subsystem toy: verify, certificate contents, simulation, SMT files."""
import json
from pathlib import Path

import pytest

from cvnl_lang.cli import main

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("toy_run")
    rc = main(["verify", str(EXAMPLES / "toy/toy2.net"), "-o", str(out), "--search", "uniform", "--no-plots"])
    return rc, out


def test_toy_is_certified_with_a_self_contained_certificate(toy_run):
    rc, out = toy_run
    assert rc == 0
    cert = json.loads((out / "certificate.json").read_text())
    assert cert["result"] == "certified"
    assert set(cert["region"]) == {"A", "B"}
    for name, r in cert["region"].items():
        assert r["candidate"] == "quadratic"
        assert float(r["level_float"]) > 0
        assert len(r["P"]) == len(r["states"])
    # every answer the region rests on is a certified bound, none is a timeout or unknown
    assert cert["obligations"], "the certificate must list the answers it rests on"
    assert all(o["answer"] in ("BOUNDED", "EMPTY", "PROVED") for o in cert["obligations"])
    local = next(s for s in cert["steps"] if s["name"] == "local")
    assert local["ok"] and local["Lambda"] and local["p"]
    assert (out / "report.md").read_text().startswith("# cvnl verification report")
    assert json.loads((out / "bounds.json").read_text())["local"]


@pytest.mark.slow
def test_toy_trajectories_from_the_certified_set_converge(toy_run):
    from cvnl_lang.verify.simulate import simulate_certificate
    _rc, out = toy_run
    cert = json.loads((out / "certificate.json").read_text())
    r = simulate_certificate(cert, n_inside=1000, n_outside=200, seed=1, T=30.0)
    assert r["inside"] == 1000
    assert r["inside_converged"] == r["inside"]


def test_toy_smt_files_are_the_decided_statements(toy_run):
    _rc, out = toy_run
    manifest = json.loads((out / "smt" / "manifest.json").read_text())
    cert = json.loads((out / "certificate.json").read_text())
    assert [(r["id"], r["key"]) for r in manifest["obligations"]] == [(o["id"], o["key"]) for o in cert["obligations"]]
    files = list((out / "smt").rglob("*.smt2"))
    assert any(f.name.startswith(("local_gain.", "local_w_gain.")) for f in files)
    assert any(f.name.startswith("gain.") for f in files)
    assert not any(f.name.startswith("reach.") for f in files), "ineq5 is not claimed at reach_direct levels"


def test_rerun_uses_the_answer_cache(toy_run, tmp_path):
    import shutil
    _rc, out = toy_run
    again = tmp_path / "again"
    shutil.copytree(out / "cache", again / "cache")
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.semantics import load_model
    from cvnl_lang.verify.run.strategy import run_strategy
    from cvnl_lang.verify.run.candidates import build_candidates
    from cvnl_lang.verify.verifiers.builtin import BuiltinVerifier
    ir = load_model(str(EXAMPLES / "toy/toy2.net"))
    der = derive(ir)
    outcome = run_strategy(ir, der, build_candidates(ir, der), BuiltinVerifier(30), search="uniform",
                           cache_dir=again / "cache")
    assert outcome.result == "certified"
    assert outcome.ledger.cached > 0


@pytest.mark.slow
def test_recheck_passes_on_the_certificate_and_fails_when_tampered(toy_run, tmp_path):
    import shutil
    from fractions import Fraction
    _rc, out = toy_run
    assert main(["recheck", str(out)]) == 0
    run = tmp_path / "run"
    shutil.copytree(out, run)
    cert = json.loads((run / "certificate.json").read_text())
    # leaves live in the run's answer cache (memory stays bounded); tamper with one band proof's claim
    target = next(o for o in cert["obligations"] if o["id"].startswith(("reach_direct.", "reach_band."))
                  and o.get("certificate_file"))
    path = run / target["certificate_file"]
    entry = json.loads(path.read_text())
    assert entry["certificate"]["format"] == "cvnl.bnb/2"
    entry["certificate"]["bound"] = str(Fraction(entry["certificate"]["bound"]) / 2 - 1)  # a tighter, false claim
    path.write_text(json.dumps(entry))
    assert main(["recheck", str(run)]) == 1
