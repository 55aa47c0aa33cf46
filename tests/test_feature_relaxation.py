"""Couplings that are not affine in their source but separate into target parts times source
features (sin(t_j - t_i) = sin t_j cos t_i - cos t_j sin t_i, x_i tanh(x_j), x_j^2) are bounded by
the features' ranges over the source's certified box, so a reach query runs in the target's own
dimension (compiler/passes/relax.sup_over_features, verify/arb/ranges.py); the checker separates
them with its own code and re-derives the same statement.

Checked here: the relaxation never lies below the original term (sampling), the ranges contain
the feature's values and are tight, a term that does not separate keeps its source variable, and
on two pendulums joined by a sine spring (not a power grid, not Van der Pol) the reach queries are
two-dimensional, the run certifies, `recheck` re-derives it, and forged statements are rejected.
"""
from __future__ import annotations

import json
import shutil
from fractions import Fraction as F
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.cli import main
from cvnl_lang.compiler.passes.relax import separate, sup_over_box
from cvnl_lang.verify.arb.ranges import feature_range
from cvnl_lang.verify.check import check_run

ti, wi, tj, wj = sp.symbols("A.theta A.omega B.theta B.omega", real=True)
SOURCE_BOX = {tj: (F(-6, 5), F(7, 5)), wj: (F(-2), F(1))}
TARGET_BOX = {ti: (F(-3, 2), F(3, 2)), wi: (F(-3), F(3))}

SEPARABLE = [
    ("sine spring", (wi + ti / 3) * sp.Rational(3, 10) * sp.sin(tj - ti)),
    ("cosine line", wi * sp.cos(tj - ti) - wi),
    ("tanh input", ti * sp.tanh(wj) + wi * tj ** 2),
    ("mixed", wi * sp.sin(tj - ti) * wj + ti * wi * sp.exp(wj / 4)),
]


def _samples(box, n, rng):
    return {s: rng.uniform(float(lo), float(hi), n) for s, (lo, hi) in box.items()}


@pytest.mark.parametrize("name,expr", SEPARABLE, ids=[c[0] for c in SEPARABLE])
def test_relaxed_term_is_never_below_the_term(name, expr):
    relaxed, left = sup_over_box(expr, SOURCE_BOX, feature_range)
    assert left == [] and not (relaxed.free_symbols & {tj, wj}), relaxed
    rng = np.random.default_rng(0)
    f = sp.lambdify([ti, wi, tj, wj], expr, "numpy")
    g = sp.lambdify([ti, wi], relaxed, "numpy")
    for _ in range(20):   # target points, each against many source points
        t = _samples(TARGET_BOX, 1, rng)
        s = _samples(SOURCE_BOX, 4000, rng)
        worst = np.max(f(t[ti], t[wi], s[tj], s[wj]))
        assert g(t[ti][0], t[wi][0]) >= worst - 1e-12, (name, worst)


def test_the_sine_spring_separates_into_two_features():
    parts = separate(sp.sin(tj - ti) * wi, {tj, wj})
    assert set(parts) == {sp.sin(tj), sp.cos(tj)}
    assert sp.simplify(parts[sp.sin(tj)] - wi * sp.cos(ti)) == 0


@pytest.mark.parametrize("name,expr", SEPARABLE, ids=[c[0] for c in SEPARABLE])
def test_the_checker_derives_the_same_relaxation_with_its_own_code(name, expr):
    from cvnl_lang.verify.check.argument import relax
    from cvnl_lang.verify.check.statements import same_expr
    ours, left = sup_over_box(expr, SOURCE_BOX, feature_range)
    theirs, left_checker = relax(expr, SOURCE_BOX)
    assert left == left_checker == [] and same_expr(ours, theirs)


def test_a_term_that_does_not_separate_keeps_its_source_variable():
    expr = wi * sp.tanh(tj - ti)
    relaxed, left = sup_over_box(expr, SOURCE_BOX, feature_range)
    assert relaxed == expr and left == [tj]


@pytest.mark.parametrize("phi,true_lo,true_hi", [
    (sp.sin(tj), np.sin(-1.2), np.sin(1.4)),
    (sp.cos(tj), np.cos(1.4), 1.0),
    (tj ** 2, 0.0, 1.96),
    (sp.tanh(wj), np.tanh(-2.0), np.tanh(1.0)),
])
def test_feature_ranges_contain_the_values_and_are_tight(phi, true_lo, true_hi):
    lo, hi = feature_range(phi, {s: SOURCE_BOX[s] for s in phi.free_symbols})
    assert lo <= true_lo <= true_hi <= hi
    assert float(hi - lo) <= (true_hi - true_lo) + 0.08   # 64 pieces: within a few percent


def test_a_feature_with_a_pole_in_the_box_has_no_range():
    assert feature_range(sp.tan(tj), {tj: (F(1), F(2))}) is None


MODEL = """network pendulums {
  subsystem A { state theta in [-1.5, 1.5]; state omega in [-3, 3]
                der theta = omega; der omega = -sin(theta) - 0.6 * omega }
  subsystem B { state theta in [-1.5, 1.5]; state omega in [-3, 3]
                der theta = omega; der omega = -1.2 * sin(theta) - 0.8 * omega }
  coupling A <- B: der omega += 0.1 * sin(B.theta - A.theta)
  coupling B <- A: der omega += 0.1 * sin(A.theta - B.theta)
  lyapunov quadratic { }
  verify { steps = [local, reach(quadratic)] }
}
"""


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("pendulums")
    (d / "p.net").write_text(MODEL)
    assert main(["verify", str(d / "p.net"), "-o", str(d / "run"), "--no-plots", "--no-estimates",
                 "--jobs", "1"]) == 0
    return d / "run"


@pytest.mark.slow
def test_reach_queries_of_a_sine_spring_run_in_the_targets_dimension(pendulum_run):
    cert = json.loads((pendulum_run / "certificate.json").read_text())
    reach = [o for o in cert["obligations"] if o["id"].startswith(("reach_band", "reach_direct", "gain."))]
    assert reach, "the run decided no reach query"
    for o in reach:
        owner = o["id"].split(".")[1]
        assert all(v.startswith(owner + ".") for v in o["obligation"]["variables"]), o["obligation"]["variables"]
    assert check_run(str(pendulum_run)).ok


def _forge(run, tmp_path, edit) -> Path:
    out = tmp_path / "forged"
    shutil.copytree(run, out)
    cert = json.loads((out / "certificate.json").read_text())
    edit(cert)
    (out / "certificate.json").write_text(json.dumps(cert))
    return out


@pytest.mark.slow
def test_a_forged_source_box_is_rejected(pendulum_run, tmp_path):
    """A narrower box would give narrower feature ranges: the box must still cover the source's set."""
    def shrink(cert):
        step = next(s for s in cert["steps"] if s["name"] == cert["region"]["A"]["step"])
        step["source_boxes"][0]["B"]["theta"] = ["-1/100", "1/100"]
    report = check_run(str(_forge(pendulum_run, tmp_path, shrink)), leaves=False)
    assert not report.ok and "source box" in report.failure, report.failure


@pytest.mark.slow
def test_a_forged_relaxed_statement_is_rejected(pendulum_run, tmp_path):
    """The obligation a reach answer decided must be the relaxation the checker derives itself: one
    with a feature's half-range shrunk (a smaller sup, an easier proof) is not accepted for it."""
    def shrink_a_range(cert):
        o = next(o for o in cert["obligations"] if o["id"].startswith(("reach_band", "reach_direct")))
        nodes = o["obligation"]["goal"]["nodes"]
        k = next(k for k, node in enumerate(nodes) if node[0] == "fn" and node[1] == "abs")
        scale = next(j for j, node in enumerate(nodes) if node[0] == "mul" and k in node[1:])
        number = next(j for j in nodes[scale][1:] if nodes[j][0] == "num")
        nodes[number] = ["num", "1/1000"]
    report = check_run(str(_forge(pendulum_run, tmp_path, shrink_a_range)), leaves=False)
    assert not report.ok and "another expression" in report.failure, report.failure
