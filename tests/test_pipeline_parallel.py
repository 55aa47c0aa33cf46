"""Worker processes change where queries run, never what is certified: the toy model verified with
one job and with two (step 0 in threads over a process pool, batches in parallel) gives the same
certificate, obligations in the same order."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from cvnl_lang.cli import main

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _core(out):
    cert = json.loads((out / "certificate.json").read_text())
    steps = [{k: s.get(k) for k in ("name", "ok", "levels", "scale")} for s in cert["steps"]]
    answers = [(o["id"], o["answer"], o.get("bound")) for o in cert["obligations"]]
    return cert["result"], cert["region"], steps, answers


@pytest.mark.slow   # 5 s (a worker pool's start); the threads and recording tests below stay fast
def test_two_jobs_give_the_one_job_certificate(tmp_path, monkeypatch):
    one, two = tmp_path / "one", tmp_path / "two"
    assert main(["verify", str(EXAMPLES / "toy/toy2.net"), "-o", str(one), "--no-plots", "--jobs", "1"]) == 0
    log = tmp_path / "costs.tsv"
    monkeypatch.setenv("CVNL_OBLIGATION_LOG", str(log))  # the workers' per-obligation cost log
    assert main(["verify", str(EXAMPLES / "toy/toy2.net"), "-o", str(two), "--no-plots", "--jobs", "2"]) == 0
    a, b = _core(one), _core(two)
    assert a[0] == b[0] == "certified"
    assert a == b
    assert len(a[3]) > 10
    rows = [line.split("\t") for line in log.read_text().splitlines()]
    assert rows and all(len(r) == 4 and float(r[2]) >= 0 for r in rows)
    assert {r[0] for r in rows} & {o[0] for o in b[3]}  # batches went to the workers, each line names its obligation


def test_threads_keep_each_subsystems_recorded_answers(tmp_path):
    """Step 0 runs subsystems side by side: each one's levels rest on its own queries only."""
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.semantics import load_model
    from cvnl_lang.verify.run.engine import Context, step0
    from cvnl_lang.verify.answers.ledger import Ledger
    from cvnl_lang.verify.run.candidates import build_candidates
    from cvnl_lang.verify.verifiers.builtin import BuiltinVerifier
    from fractions import Fraction
    ir = load_model(str(EXAMPLES / "toy/toy2.net"))
    der = derive(ir)
    verifier = BuiltinVerifier(60.0, jobs=2)
    try:
        ledger = Ledger(verifier)
        ctx = Context(ir, der, build_candidates(ir, der), ledger, eps=Fraction(1, 10 ** 4), margin=Fraction(1, 10 ** 4))
        with ledger.recording() as outer:
            iso = step0(ctx, ["quadratic"])
    finally:
        verifier.close()
    for name, lv in iso["quadratic"].items():
        assert lv.ok and lv.entries
        assert all(e.meta.get("subsystem") == name for e in lv.entries), name
    assert len(outer.entries) == sum(len(lv.entries) for lv in iso["quadratic"].values())
    assert [e.id for e in ledger.entries] == [e.id for lv in iso["quadratic"].values() for e in lv.entries]


def test_a_recording_closes_its_own_recorder_when_an_enclosing_one_holds_the_same_answers():
    """A thread's first recording holds exactly what the thread's own recorder holds when it closes:
    closing it must not close the enclosing one (which would then miss later answers while the
    closed one kept collecting them: a step resting on answers it never used)."""
    from fractions import Fraction

    import sympy as sp

    from cvnl_lang.compiler.obligation import Obligation
    from cvnl_lang.verify.answers.ledger import Ledger
    from cvnl_lang.verify.verifiers.builtin import BuiltinVerifier
    x = sp.Symbol("S1.x1", real=True)

    def query(k):
        return Obligation(f"q{k}", "box", (x,), {x: (Fraction(-1), Fraction(1))}, (), x * k, None)
    ledger = Ledger(BuiltinVerifier(30.0))
    with ledger.recording() as outer:
        with ledger.recording() as inner:
            first = ledger.sup(query(1))
        assert outer.entries == inner.entries == [first]
        second = ledger.sup(query(2))
    assert inner.entries == [first]
    assert outer.entries == [first, second]
