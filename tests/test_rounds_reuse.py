"""The final outputs of `cvnlc run` with coupling-aware rounds come from the best round's own
verification (commands/run.py ``_write_final``, train/coupled.py ``RoundResult.run``): nothing is
verified again, OUT's certificate states exactly the best round's claim (its region, steps and
obligations), however many rounds wrote OUT after it, and `cvnlc recheck OUT` re-derives it; the
report's estimates are computed once, for the final certificate. Networks: toyn / toy2 (a 2-D and
a 1-D subsystem, not Van der Pol)."""
from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np
import pytest

from cvnl_lang.train import coupled

TOYN = Path(__file__).parent / "data" / "toyn"


def _claim(cert: dict) -> dict:
    """What a certificate states, without its timings."""
    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k not in ("wall_s", "time_s")}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x
    return {k: strip(cert[k]) for k in ("result", "region", "steps", "obligations", "candidates")}


def test_only_the_best_round_so_far_keeps_its_verification():
    history = [coupled.RoundResult(0, 5.0, "certified", 0, Path("w0"), run="run0")]
    coupled._keep_best_run(history)
    assert history[0].run == "run0"
    history.append(coupled.RoundResult(1, 6.0, "certified", 0, Path("w1"), run="run1"))
    coupled._keep_best_run(history)
    assert [r.run for r in history] == [None, "run1"]
    history.append(coupled.RoundResult(2, 9.0, "unknown", 2, Path("w2"), run="run2"))
    coupled._keep_best_run(history)    # an uncertified round is never the best over a certified one
    assert [r.run for r in history] == [None, "run1", None]


def _scaled_nets(into: Path, factor: float) -> Path:
    """toyn's nets with the output layer scaled: V' = factor V, another certificate."""
    into.mkdir(parents=True)
    for name in ("A", "B"):
        layers = dict(np.load(TOYN / f"{name}.npz"))
        layers["W2"], layers["b2"] = layers["W2"] * factor, layers["b2"] * factor
        np.savez(into / f"{name}.npz", **layers)
    return into


@pytest.mark.slow
def test_the_final_outputs_are_the_best_rounds_own_after_a_later_round_wrote_out(tmp_path, monkeypatch):
    from cvnl_lang.commands import run as run_command
    from cvnl_lang.verify.check import check_run
    from cvnl_lang.verify.run import job

    model, out = TOYN / "toyn.net", tmp_path / "out"

    def round_verification(weights):   # as run.py verifies a round: no plots, no estimates
        return job.verify_model(model, out, weights=weights, plots=False, estimates=False)

    best = round_verification(TOYN)
    best_claim = _claim(json.loads((out / "certificate.json").read_text()))
    best_nets = {n: (out / "weights" / f"{n}.npz").read_bytes() for n in ("A", "B")}
    later = round_verification(_scaled_nets(tmp_path / "later", 3.0))
    later_claim = _claim(json.loads((out / "certificate.json").read_text()))
    assert later_claim != best_claim

    def no_verification(*args, **kwargs):
        raise AssertionError("the final outputs must not verify again")
    monkeypatch.setattr(job, "verify_model", no_verification)
    args = argparse.Namespace(no_plots=True, no_estimates=False)
    assert run_command._write_final(args, out, best) == 0
    cert = json.loads((out / "certificate.json").read_text())
    assert _claim(cert) == best_claim
    assert {n: (out / "weights" / f"{n}.npz").read_bytes() for n in ("A", "B")} == best_nets
    report = json.loads((out / "report.json").read_text())
    assert report["final_total_area"] == best.total_area
    assert "skipped" not in str(report["truth_estimates"].get("error"))   # the estimates, once, here
    checked = check_run(str(out), jobs=2)
    assert checked.ok, checked.failure
    # the best round written last (OUT's run files and smt/ already its own): those are not written again
    from cvnl_lang.verify.outputs import write

    def no_files(*args, **kwargs):
        raise AssertionError("the run files are already the best round's")
    monkeypatch.setattr(write, "_write_smt", no_files)
    monkeypatch.setattr(write, "_write_run_files", no_files)
    assert run_command._write_final(args, out, best, run_files=False) == 0
    assert _claim(json.loads((out / "certificate.json").read_text())) == best_claim


@pytest.mark.slow
def test_cvnlc_run_with_rounds_verifies_each_round_once_and_no_more(tmp_path, capsys, monkeypatch):
    from train_helpers import TINY, toy2_neural

    from cvnl_lang.cli import main
    from cvnl_lang.verify.check import check_run
    from cvnl_lang.verify.run import job

    calls = []
    verify_model = job.verify_model

    def counted(*args, **kwargs):
        calls.append(kwargs.get("estimates"))
        return verify_model(*args, **kwargs)
    monkeypatch.setattr(job, "verify_model", counted)
    from cvnl_lang import progress
    monkeypatch.setenv(progress.INTERVAL_ENV, "5")
    model = tmp_path / "model"
    model.mkdir()
    (model / "ir.json").write_text(toy2_neural({**TINY, "coupling_rounds": 2}).dumps())
    out = tmp_path / "out"
    rc = main(["run", str(model), "-o", str(out), "--jobs", "1", "--no-plots"])
    captured = capsys.readouterr()
    assert rc in (0, 2), captured.err
    summary = json.loads((out / "rounds" / "summary.json").read_text())
    rounds = [r["round"] for r in summary["rounds"]]
    # one verification per round, none for the final outputs; no round computes the estimates
    assert len(calls) == len(rounds) and not any(calls), calls
    assert captured.err.count("── Step 0") == len(rounds)
    assert re.search(rf"══ final: round {summary['final']}'s certificate", captured.err)
    _progress_is_told_round_by_round(captured, summary, rounds)
    cert = json.loads((out / "certificate.json").read_text())
    own = json.loads((out / "rounds" / str(summary["final"]) / "certificate.json").read_text())
    assert _claim(cert) == _claim(own)
    assert [ln for ln in captured.out.splitlines() if ln.startswith("result: ")] == \
        [captured.out.rstrip().splitlines()[-1]]
    # smt/ states the final certificate's answers (each keyed by its cached answer)
    manifest = json.loads((out / "smt" / "manifest.json").read_text())["obligations"]
    assert [(r["id"], r["key"][:24]) for r in manifest] == \
        [(o["id"], Path(o["certificate_file"]).stem) for o in cert["obligations"]]
    report = json.loads((out / "report.json").read_text())
    assert "skipped" not in str(report["truth_estimates"].get("error"))
    for k in rounds:
        assert "skipped" in json.loads((out / "rounds" / str(k) / "report.json").read_text())["truth_estimates"]["error"]
    if cert["result"] == "certified":
        checked = check_run(str(out), jobs=2)
        assert checked.ok, checked.failure


def _progress_is_told_round_by_round(captured, summary, rounds):
    """(The same run as above: one `cvnlc run` with two rounds serves both tests' assertions.) A header
    for every round, in order, then the final outputs'; each round's result as a round's line in its
    section; the line that reads like the end of the job printed once, at its end."""
    err = captured.err
    assert rounds[0] == 0 and len(rounds) >= 2, summary
    sections = re.findall(r"══ (round \d+ of 2|final)", err)
    assert sections == [f"round {k} of 2" for k in rounds] + ["final"], err
    for k in rounds:
        line = re.search(rf"round {k}: (certified|unknown|refuted), area \d+\.\d\d", err)
        assert line and err.index(f"══ round {k} of 2") < line.start(), err
    result_lines = [ln for ln in captured.out.splitlines() if ln.startswith("result: ")]
    assert len(result_lines) == 1 and captured.out.rstrip().splitlines()[-1].startswith("result: "), captured.out
    assert f"final: round {summary['final']}'s certificate, report and plots, from its own verification" in err
