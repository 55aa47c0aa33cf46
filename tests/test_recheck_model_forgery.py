"""`cvnlc recheck` re-validates the model it reads from certificate.json: every rule of the front
end that the argument relies on is checked again there, from the certificate alone.

The run certifies three scalar cubic decays A <- B and C <- A (not Van der Pol). Each forgery
edits a copy of its certificate.json as a forger would, and restates the region as Step 1's
product (the argument that reads the least); the checker must reject it naming the rule broken.
"""
import copy
import json
import shutil
from pathlib import Path

import pytest

from cvnl_lang.cli import main
from cvnl_lang.verify.check import check_run

MODEL = """network abc {
  subsystem A { state x in [-2, 2]; der x = -x - x^3 }
  subsystem B { state z in [-2, 2]; der z = -z - z^3 }
  subsystem C { state w in [-2, 2]; der w = -w - w^3 }
  coupling A <- B: der x += 0.1 * B.z
  coupling C <- A: der w += 0.1 * A.x
  lyapunov quadratic { Q = identity }
  verify { steps = [local] }
}
"""


def _times(k, e):
    return {"op": "*", "args": [{"num": str(k)}, e]}


def _plus(a, b):
    return {"op": "+", "args": [a, b]}


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("abc")
    (d / "abc.net").write_text(MODEL)
    assert main(["verify", str(d / "abc.net"), "-o", str(d / "run"), "--no-plots", "--jobs", "1"]) == 0
    return d / "run"


def _forge(run: Path, tmp_path: Path, edit) -> Path:
    out = tmp_path / "forged"
    shutil.copytree(run, out)
    cert = json.loads((out / "certificate.json").read_text())
    local = next(s for s in cert["steps"] if s["name"] == "local")
    for n, r in cert["region"].items():
        r["step"], r["level"] = "local", local["p"][n]
    edit(cert)
    (out / "certificate.json").write_text(json.dumps(cert))
    return out


def _sub(cert, name):
    return next(s for s in cert["model"]["subsystems"] if s["name"] == name)


def _coupling(cert, target):
    return next(c for c in cert["model"]["couplings"] if c["target"] == target)


def test_the_region_restated_as_step_1_still_rechecks(run, tmp_path):
    """The forgeries' baseline: only the region edit, which is a true claim."""
    assert main(["recheck", str(_forge(run, tmp_path, lambda c: None))]) == 0


def _coupling_reads_a_third_subsystem(cert):
    cp = _coupling(cert, "A")
    cp["expr"] = _plus(cp["expr"], _times(30, {"var": ["C", "w"]}))


def _equation_reads_another_subsystem(cert):
    eq = _sub(cert, "A")["equations"]
    eq["x"] = _plus(eq["x"], _times(30, {"var": ["C", "w"]}))
    cert["isolated"]["quadratic"]["A"]["ok"] = False


@pytest.mark.parametrize("forgery", [_coupling_reads_a_third_subsystem, _equation_reads_another_subsystem])
def test_the_reported_forgeries_exit_1_naming_the_scope_rule(run, tmp_path, capsys, forgery):
    # the forged linear block [[-1, 30], [0.1, -1]] has the eigenvalue +0.73: the claim is false
    forged = _forge(run, tmp_path, forgery)
    assert main(["recheck", str(forged)]) == 1
    out = capsys.readouterr()
    assert "model rule scope" in out.out + out.err and "C.w" in out.out + out.err


def _set(path_fn, value):
    def edit(cert):
        obj, key = path_fn(cert)
        obj[key] = value
    return edit


FORGERIES = {
    "a state of a nonexistent subsystem": (
        "scope", lambda c: _coupling(c, "A").update(expr=_plus(_coupling(c, "A")["expr"], {"var": ["Z", "q"]}))),
    "a coupling that writes into its source": ("writes", _set(lambda c: (_coupling(c, "A"), "state"), "z")),
    "a renamed state": ("scope", lambda c: (_sub(c, "A")["states"][0].update(name="y"),
                                           _sub(c, "A").update(equations={"y": _sub(c, "A")["equations"]["x"]}))),
    "a domain that excludes 0": ("domain", _set(lambda c: (_sub(c, "A")["states"][0], "lo"), "0.5")),
    "an unbounded domain": ("domain", _set(lambda c: (_sub(c, "B")["states"][0], "hi"), "1e300")),
    "a non-finite number": ("numbers", _set(lambda c: (_sub(c, "B")["equations"], "z"), {"num": "inf"})),
    "a number that is not text": ("numbers", _set(lambda c: (_sub(c, "B")["equations"], "z"), {"num": float("nan")})),
    "a subsystem declared twice": ("unique", lambda c: c["model"]["subsystems"].append(
        dict(copy.deepcopy(_sub(c, "A")), equations={"x": {"var": ["A", "x"]}}))),
    "a state declared twice": ("unique", lambda c: _sub(c, "A")["states"].append(copy.deepcopy(_sub(c, "A")["states"][0]))),
    "a coupling of a subsystem to itself": ("endpoints", _set(lambda c: (_coupling(c, "A"), "source"), "A")),
    "a coupling from an undeclared subsystem": ("endpoints", _set(lambda c: (_coupling(c, "A"), "source"), "Z")),
    "an equation of a state that does not exist": ("equations", lambda c: _sub(c, "B")["equations"].update(
        q={"var": ["B", "z"]})),
    "a name that is not an identifier": ("names", _set(lambda c: (_sub(c, "C"), "name"), "C.w")),
    "an unknown function": ("numbers", _set(lambda c: (_sub(c, "B")["equations"], "z"),
                                            {"call": "eval", "args": [{"var": ["B", "z"]}]})),
    "a function with two arguments": ("numbers", _set(lambda c: (_sub(c, "B")["equations"], "z"),
                                                      {"call": "sin", "args": [{"var": ["B", "z"]}] * 2})),
    "an exponent beyond the language's bound": ("numbers", _set(lambda c: (_sub(c, "B")["equations"], "z"),
                                                                {"op": "^", "args": [{"var": ["B", "z"]}, {"num": "100001"}]})),
}


@pytest.mark.parametrize("name", list(FORGERIES))
def test_model_forgery_is_rejected_naming_its_rule(run, tmp_path, name):
    rule, edit = FORGERIES[name]
    report = check_run(str(_forge(run, tmp_path, edit)), leaves=False)
    assert not report.ok
    assert f"model rule {rule}" in report.failure, report.failure


def test_a_quadratic_candidate_that_is_not_positive_definite_is_rejected(run, tmp_path):
    """{x'Px <= c} with P <= 0 is no ellipsoid: its projections would pass for any domain."""
    def negate(cert):
        for where in (cert["candidates"]["quadratic"]["A"], cert["region"]["A"]):
            where["P"] = [["-1/2"]]
    report = check_run(str(_forge(run, tmp_path, negate)), leaves=False)
    assert not report.ok and "not positive definite" in report.failure, report.failure


def test_a_region_with_a_zero_level_is_not_a_region(run, tmp_path):
    def vacuous(cert):
        cert["region"]["B"]["level"] = "0"
    report = check_run(str(_forge(run, tmp_path, vacuous)), leaves=False)
    assert not report.ok and "level of B is not positive" in report.failure, report.failure


def test_repeated_coupling_entries_add_up_as_the_language_means(run, tmp_path):
    """Two entries of one (target, source, state) are the sum `der x += a; der x += b`: the checker
    reads the model they make, so doubling a coupling's term is checked as the doubled model."""
    def double(cert):
        cert["model"]["couplings"].append(copy.deepcopy(_coupling(cert, "A")))
    report = check_run(str(_forge(run, tmp_path, double)), leaves=False)
    # Step 1's gains were bounded for 0.1 * B.z, not 0.2 * B.z: the argument no longer follows
    assert not report.ok and report.failure.startswith("local"), report.failure
