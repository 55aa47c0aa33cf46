"""Progress on a terminal and in a log (cvnl_lang/progress.py): phase headers for the steps, counts
and ETAs, a heartbeat that keeps a log from falling silent, plain lines when stderr is not a
terminal; training's done/running/waiting line; `cvnlc run`'s rounds with a header each and the
result line once, at the end. The networks are toy2 (a 2-D and a 1-D subsystem), not Van der Pol."""
from __future__ import annotations

import io
import json
import re
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from cvnl_lang import progress
from cvnl_lang.verify.verifiers.builtin import BuiltinVerifier

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


class _TimedLog(io.StringIO):
    """A log file that remembers when each line was written (a stream that is not a terminal)."""

    def __init__(self):
        super().__init__()
        self.stamps: list[float] = []

    def write(self, text):
        self.stamps += [time.monotonic()] * text.count("\n")
        return super().write(text)

    def isatty(self):
        return False


class _Unhurried(BuiltinVerifier):
    """The built-in verifier with a pause before each call: the steps of a small network then last
    long enough for a tiny heartbeat interval to show them. Its answers are the built-in's."""

    PAUSE_S = 0.1

    def sup(self, ob, tol):
        time.sleep(self.PAUSE_S)
        return super().sup(ob, tol)

    def prove(self, ob, max_boxes=None):
        time.sleep(self.PAUSE_S)
        return super().prove(ob, max_boxes)

    def sup_many(self, obs, tol):
        time.sleep(self.PAUSE_S)
        return super().sup_many(obs, tol)

    def prove_many(self, obs, max_boxes=None):
        time.sleep(self.PAUSE_S)
        return super().prove_many(obs, max_boxes)


def _toy2():
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.semantics import load_model
    from cvnl_lang.verify.run.candidates import build_candidates
    ir = load_model(str(EXAMPLES / "toy/toy2.net"))
    der = derive(ir)
    return ir, der, build_candidates(ir, der)


def _levels(outcome):
    return {n: r["level"] for n, r in outcome.region.items()}, [e.key for e in outcome.ledger.entries]


def _gaps(log: _TimedLog, t0: float, t1: float) -> list[float]:
    stamps = [t0] + log.stamps + [t1]
    return [b - a for a, b in zip(stamps, stamps[1:])]


def test_the_heartbeat_keeps_a_log_of_one_long_silent_job_within_the_interval():
    interval = 0.2
    log = _TimedLog()
    t0 = time.monotonic()
    with progress.session(interval=interval, stream=log) as rep:
        rep.phase("Step 2: reach(quadratic)")
        with rep.activity("chain 1: iteration 1 of at most 40") as act:
            for k in range(1, 11):   # one long search that prints nothing itself
                time.sleep(0.1)
                act.update(f"chain 1: iteration {k + 1} of at most 40", eta_s=0.1 * (10 - k))
    t1 = time.monotonic()
    lines = log.getvalue().splitlines()
    assert max(_gaps(log, t0, t1)) < interval, log.getvalue()
    beats = lines[1:]
    assert len(beats) >= 3 and all("… Step 2: reach(quadratic) (" in ln for ln in beats), lines
    assert all(re.search(r"chain 1: iteration \d+ of at most 40 \(\d+\.\ds, ETA ~\d+\.\ds\)", ln) for ln in beats), lines


@pytest.mark.slow
def test_a_log_gets_step_headers_counts_and_a_line_within_every_interval():
    from cvnl_lang.verify.run.strategy import run_strategy
    ir, der, cands = _toy2()
    interval = 0.3
    log = _TimedLog()
    t0 = time.monotonic()
    with progress.session(interval=interval, stream=log):
        outcome = run_strategy(ir, der, cands, _Unhurried(30), search="uniform")
    t1 = time.monotonic()
    text = log.getvalue()
    lines = text.splitlines()
    assert "\r" not in text and "\x1b" not in text   # a log gets plain lines, no redraws
    headers = [ln.split("── ", 1)[1] for ln in lines if "── " in ln]
    assert [h.split(":")[0] for h in headers] == ["Step 0", "Step 1", "Step 2"]
    assert "reach(quadratic)" in headers[2] and "2 subsystems" in headers[0]
    # the heartbeat: no gap between lines (from the start to the end) reaches the interval
    gaps = _gaps(log, t0, t1)
    assert len(lines) >= 5 and max(gaps) < interval, (max(gaps), text)
    beats = [ln for ln in lines if " … " in ln]
    assert beats and all(re.match(r"\[\s*\d+\.\ds\] … ", ln) for ln in beats)
    # each heartbeat names the step it is in, with counts: subsystems done, a batch's obligations
    phase_of = {}
    current = None
    for ln in lines:
        if "── " in ln:
            current = ln.split("── ", 1)[1].rstrip(" ─")
        elif " … " in ln:
            assert current is not None and current in ln, ln
            phase_of.setdefault(current.split(":")[0], []).append(ln)
    assert any(re.search(r"\b[01]/2 done", ln) for ln in phase_of.get("Step 0", [])), text
    assert any(re.search(r"batch \d+: .*\(\d+ obligations\)", ln) for ln in beats), text
    # progress is output only: the same levels and answers as a run with no one listening
    assert outcome.result == "certified"
    assert _levels(outcome) == _levels(run_strategy(ir, der, cands, BuiltinVerifier(30), search="uniform"))


def test_the_heartbeat_interval_comes_from_the_environment(monkeypatch):
    monkeypatch.setenv(progress.INTERVAL_ENV, "0.5")
    assert progress.interval_from_env() == 0.5
    for off in ("0", "off"):
        monkeypatch.setenv(progress.INTERVAL_ENV, off)
        assert progress.interval_from_env() is None
    monkeypatch.setenv(progress.INTERVAL_ENV, "soon")
    assert progress.interval_from_env() == progress.DEFAULT_INTERVAL_S
    monkeypatch.delenv(progress.INTERVAL_ENV)
    assert progress.interval_from_env() == progress.DEFAULT_INTERVAL_S <= 60


def test_a_quiet_session_prints_nothing_and_stays_quiet_inside():
    log = _TimedLog()
    with progress.session(enabled=False, interval=0.05, stream=log):
        with progress.session(stream=log) as inner:   # a command's quiet flag holds inside it too
            inner.phase("Step 0")
            inner.line("nothing")
            with inner.activity("chain 1"):
                time.sleep(0.1)
    assert log.getvalue() == "" and progress.current() is not inner and not progress.current().enabled


def test_a_chains_eta_follows_its_contraction():
    from cvnl_lang.verify.steps.chain import iterations_left
    target = {"A": 1.0, "B": 2.0}
    # the largest log-ratio falls from log 8 to log 4 to log 2: one more halving reaches the target
    assert iterations_left([{"A": 8.0, "B": 2.0}, {"A": 4.0, "B": 2.0}, {"A": 2.0, "B": 2.0}], target) == 1
    assert iterations_left([{"A": 8.0, "B": 2.0}, {"A": 1.0, "B": 2.0}], target) == 0
    assert iterations_left([{"A": 8.0, "B": 2.0}, {"A": 8.0, "B": 2.0}], target) is None   # no contraction
    assert iterations_left([{"A": 8.0, "B": 2.0}], target) is None


def _job(name, epochs):
    return SimpleNamespace(name=name, subsystems=[name], settings={"training": {"epochs": epochs, "restarts": 1}})


def test_training_says_when_each_job_starts_and_how_many_are_done_running_waiting():
    from cvnl_lang.train.runner import _Progress
    jobs = [_job("A", 4), _job("B", 4), _job("C", 4)]
    log = _TimedLog()
    with progress.session(interval=None, stream=log):
        with _Progress(True, jobs) as bars:
            for job in jobs:
                bars.plan(job, "waiting")
            bars.started(jobs[0], 1)
            bars.started(jobs[1], 1)
            bars.update(jobs[0], {"event": "epoch", "epoch": 2, "epochs": 4})
            time.sleep(0.05)
            assert bars.summary() == "0/3 jobs done, 2 running, 1 waiting; epochs 2/12"
            assert bars.eta() is not None and bars.eta() > 0
            bars.update(jobs[0], {"event": "done", "residual_holdout": 1e-3, "data_mse_holdout": 2e-3, "seconds": 3})
    lines = log.getvalue().splitlines()
    assert [ln.split("] ", 1)[1] for ln in lines[:2]] == ["A: training started (4 epochs over 1 restart(s), 1 worker(s))",
                                                         "B: training started (4 epochs over 1 restart(s), 1 worker(s))"]
    assert "A: trained (held-out residual 1.00e-03" in lines[2]
    assert re.search(r"training: 1/3 jobs done, 1 running, 1 waiting; epochs 4/12, ETA ~\d", lines[3]), lines


# the header-per-round checks of `cvnlc run` share test_rounds_reuse.py's run (one 2-round run)
