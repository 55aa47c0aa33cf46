"""Issue 26: honest results (no vacuous "certified"), checked guidance when a step fails, and
`cvnlc simulate`, the report and the plots on empty, tiny and failed results.

Networks (tests/data/first_hour/): tiny_roa (two scalar systems whose certified sets are below 1%
of their domains) and mixed3 (a 1-D, a 3-D and a 2-D subsystem with tanh couplings; with Q =
identity Step 1 fails, without Q it certifies).
"""
from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import pytest

from cvnl_lang.cli import main
from cvnl_lang.exit_codes import EXIT_OK, EXIT_UNKNOWN
from cvnl_lang.verify.run import engine, region
from cvnl_lang.verify.run.engine import StepRecord

DATA = Path(__file__).resolve().parent / "data" / "first_hour"


def _verify(model: Path, out: Path, capsys, *extra) -> tuple[int, dict, str]:
    rc = main(["verify", str(model), "-o", str(out), "--jobs", "1", "--no-estimates", *extra])
    captured = capsys.readouterr()
    return rc, json.loads((out / "certificate.json").read_text()), captured.out + captured.err


def _result_line(text: str) -> str:
    return next(line for line in text.splitlines() if line.startswith("result: "))


def _simulate(out: Path, capsys) -> tuple[int, str]:
    rc = main(["simulate", str(out), "-n", "50"])
    captured = capsys.readouterr()
    return rc, captured.out + captured.err


# ------------------------------------------------------------------ the rules, on their own
def test_a_zero_level_is_no_region():
    assert region.rejection({"A": Fraction(0), "B": Fraction(1)}, None, False).startswith("level 0 for A")
    assert region.rejection({"A": None}, None, False).startswith("level 0 for A")


def test_a_region_must_contain_the_local_set():
    local = {"A": Fraction(1, 10), "B": Fraction(2, 10)}
    assert region.rejection({"A": Fraction(1, 5), "B": Fraction(1, 5)}, local, True) is None
    why = region.rejection({"A": Fraction(1, 5), "B": Fraction(1, 10)}, local, True)
    assert why == "smaller than the local step's set for B"
    # levels of another candidate are not comparable with Step 1's: only positivity is decided
    assert region.rejection({"A": Fraction(1, 100), "B": Fraction(1, 100)}, local, False) is None


# ------------------------------------------------------------------ negligible, tiny and vacuous runs
@pytest.mark.slow   # 3.5-4.5 s: a whole verification; the fast subset keeps under 90 s
def test_a_negligible_region_is_said_so_and_simulates(tmp_path, capsys):
    out = tmp_path / "tiny"
    rc, cert, text = _verify(DATA / "tiny_roa.net", out, capsys)
    assert rc == EXIT_OK and cert["result"] == "certified"
    line = _result_line(text)
    assert line.startswith("result: certified, but negligible: A 0.47%, B 0.47% of the domain's measure")
    assert set(cert["negligible"]) == {"A", "B"} and all(0 < v < region.NEGLIGIBLE_SHARE for v in cert["negligible"].values())
    md = (out / "report.md").read_text()
    assert "**Result: certified**, but **negligible**: A 0.47%, B 0.47%" in md
    report = json.loads((out / "report.json").read_text())
    assert set(report["negligible"]) == {"A", "B"}
    # every level positive and the region contains the local set
    local = next(s for s in cert["steps"] if s["name"] == "local")
    for n, r in cert["region"].items():
        assert Fraction(r["level"]) >= Fraction(local["levels"][n]) > 0
    # a set tiny against its box is still sampled (from the ellipsoid), and every trajectory converges
    rc, sim = _simulate(out, capsys)
    assert rc == 0, sim
    assert "inside the certified set: 50/50 trajectories converged" in sim
    assert "divide by zero" not in text + sim and "Traceback" not in sim
    # what each printed wall time covers
    assert "s in all (loading and deriving" in line and "the verification steps" in line
    assert "wall time of the verification steps" in md


def test_simulate_of_a_zero_level_region_explains_instead_of_crashing(tmp_path, capsys):
    out = tmp_path / "tiny"
    rc, cert, _text = _verify(DATA / "tiny_roa.net", out, capsys, "--no-plots")
    assert rc == 0
    cert["region"]["A"]["level"] = "0"           # what the run wrote: a level 0 called certified
    (out / "certificate.json").write_text(json.dumps(cert))
    rc, sim = _simulate(out, capsys)
    assert rc == EXIT_UNKNOWN
    assert "nothing to simulate: the certified set of A has level 0" in sim
    assert "Traceback" not in sim and "ValueError" not in sim


def _zero_level_reach(real):
    """reach_step as it ran, then its certified levels with the first subsystem's set at level 0:
    what the per-subsystem search certified in the issue's run."""
    def reach(ctx, kind, iso_outer, target, search, step_name, previous=None):
        uni, best = real(ctx, kind, iso_outer, target, search, step_name, previous)
        first = next(iter(iso_outer))
        for rec in (uni, best):
            if rec is not None and rec.ok and rec.levels:
                rec.levels = {**rec.levels, first: Fraction(0)}
        return uni, best
    return reach


def test_a_reach_step_with_a_zero_level_is_not_chosen(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(engine, "reach_step", _zero_level_reach(engine.reach_step))
    out = tmp_path / "zero"
    rc, cert, text = _verify(DATA / "tiny_roa.net", out, capsys)
    # the local step's set is the run's certified region, not the point the reach step offers
    assert rc == EXIT_OK and cert["result"] == "certified"
    assert {r["step"] for r in cert["region"].values()} == {"local"}
    assert all(Fraction(r["level"]) > 0 for r in cert["region"].values())
    assert "reach(quadratic) is not used: level 0 for A (a single point, not a region)" in text
    rows = json.loads((out / "report.json").read_text())["rows"]
    assert any(r.get("rejected", "") and r["step"].startswith("reach(quadratic)") for r in rows)
    # the plots show Step 1's set as the interconnected one; no convergence plot of an unused chain
    assert (out / "plots" / "sets_A.png").exists() and not (out / "plots" / "convergence.png").exists()


def test_a_region_with_a_zero_level_is_unknown_with_the_reason(tmp_path, capsys, monkeypatch):
    real = engine.step1

    def step1_with_a_point(ctx, iso_q, previous=None, form=None):
        rec = real(ctx, iso_q, previous, form)
        if rec.ok:  # Step 1 certified; its first level replaced by 0 (no search produces this today)
            rec.levels = {**rec.levels, next(iter(rec.levels)): Fraction(0)}
        return rec

    monkeypatch.setattr(engine, "step1", step1_with_a_point)
    monkeypatch.setattr(engine, "reach_step", lambda *a, **k: (StepRecord("reach(quadratic)", False, None, None, 0.0,
                                                                          {"reason": "no certified uniform scale"}), None))
    out = tmp_path / "point"
    rc, cert, text = _verify(DATA / "tiny_roa.net", out, capsys)
    assert rc == EXIT_UNKNOWN and cert["result"] == "unknown"
    assert _result_line(text).startswith("result: unknown (no region to claim: level 0 for A")
    assert cert["reason"].startswith("no region to claim") and cert["region"] == {}
    assert "**Result: unknown**: no region to claim: level 0 for A" in (out / "report.md").read_text()
    rc, sim = _simulate(out, capsys)
    assert rc == EXIT_UNKNOWN and "nothing certified to simulate" in sim
    assert not (out / "plots" / "convergence.png").exists()


# ------------------------------------------------------------------ guidance, checked
@pytest.mark.slow
def test_mixed_network_suggests_dropping_q_and_taking_it_certifies(tmp_path, capsys):
    model = DATA / "mixed3.net"
    assert "Q = identity" in model.read_text()
    out = tmp_path / "identity"
    rc, cert, text = _verify(model, out, capsys)
    assert rc == EXIT_UNKNOWN and cert["result"] == "unknown"
    assert _result_line(text).startswith("result: unknown (network local stability could not be certified)")
    # what held Step 1 back: the failing row, by how much
    assert "held back (Step 1 (local stability)): B: row B of Λp < 0 fails at p = c by" in text
    # the suggestion, checked: Step 1 without Q was run and certified
    assert "suggestion (checked): drop `Q`" in text
    # the unchecked hint is gone (`both` is the default, so naming it would help nothing)
    assert "local_gains = paper|weighted|both" not in text
    g = cert["guidance"]
    assert [s["setting"].split()[0:2] for s in g["suggestions"]] == [["drop", "`Q`"]]
    assert all(s["certifies"] for s in g["suggestions"])
    assert not any("local_gains" in s["setting"] for s in g["suggestions"])
    md = (out / "report.md").read_text()
    assert "## What held Step 1 (local stability) back, and what would help" in md and "drop `Q`" in md
    # a failed run draws no empty convergence plot, and the set plots say what is missing
    assert not (out / "plots" / "convergence.png").exists() and (out / "plots" / "sets_B.png").exists()
    assert "no convergence plot" in md
    assert "divide by zero" not in text

    # taking the suggestion: the same model without Q certifies, every level positive, the local set contained
    dropped = tmp_path / "mixed3_no_q.net"
    dropped.write_text(model.read_text().replace("lyapunov quadratic { Q = identity }", "lyapunov quadratic { }"))
    out2 = tmp_path / "network_p"
    rc, cert2, text2 = _verify(dropped, out2, capsys)
    assert rc == EXIT_OK and cert2["result"] == "certified", text2
    assert _result_line(text2).startswith("result: certified; ")
    local = next(s for s in cert2["steps"] if s["name"] == "local")
    for n, r in cert2["region"].items():
        assert Fraction(r["level"]) >= Fraction(local["levels"][n]) > 0
    rc, sim = _simulate(out2, capsys)
    assert rc == 0, sim
