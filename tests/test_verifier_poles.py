"""Poles of tan and extrema of sin/cos at the floats next to m pi/2, inverted or NaN enclosures,
and the ball-arithmetic confirmation of refutations (issue 17).

The truth is python-flint arb at 200 bits; the floats next to every m pi/2 with |m| < 2 * 10**5
(the poles pi/2 + k pi with |k| < 10**5 and the sin/cos extrema in between) are checked on the
interval and the affine path, all points in one tensor per path."""
from __future__ import annotations

import math
from fractions import Fraction as F

import flint
import numpy as np
import pytest
import sympy as sp
import torch

from cvnl_lang.compiler.obligation import Constraint, Obligation
from cvnl_lang.verify.builtin import VerifierOptions, interval, prove, sup
from cvnl_lang.verify.builtin.affine import eval_affine
from cvnl_lang.verify.builtin.confirm import confirms_violation
from cvnl_lang.verify.builtin.evaluator import Evaluator
from cvnl_lang.verify.builtin.program import compile_program
from cvnl_lang.verify.builtin.rounding import F64, INF, sanitize

x, y, z = sp.symbols("x y z", real=True)
M_LIMIT = 2 * 10**5            # every multiple m pi/2 with 0 < |m| < M_LIMIT
TRUTH_PREC = 200
FAST = VerifierOptions(time_limit_s=10)


@pytest.fixture(scope="module")
def neighbours():
    """For every m with 0 < |m| < M_LIMIT: m, the largest float below m pi/2 and the smallest
    above it, and the arb values sin, cos, tan at both floats (as float64 arrays)."""
    saved = flint.ctx.prec
    flint.ctx.prec = TRUTH_PREC
    try:
        ms = np.array([m for m in range(-M_LIMIT + 1, M_LIMIT) if m != 0], dtype=np.int64)
        half_pi = flint.arb.pi() / 2
        below, above = np.empty(len(ms)), np.empty(len(ms))
        for i, m in enumerate(ms.tolist()):
            point = half_pi * m
            f = float(point.mid())
            while flint.arb(f) > point:
                f = math.nextafter(f, -math.inf)
            while flint.arb(math.nextafter(f, math.inf)) < point:
                f = math.nextafter(f, math.inf)
            below[i], above[i] = f, math.nextafter(f, math.inf)
        truth = {}
        for side, pts in (("below", below), ("above", above)):
            sin, cos, tan = np.empty(len(ms)), np.empty(len(ms)), np.empty(len(ms))
            for i, f in enumerate(pts.tolist()):
                s, c = flint.arb(f).sin_cos()
                sin[i], cos[i], tan[i] = float(s), float(c), float(s / c)
            truth[side] = {"sin": sin, "cos": cos, "tan": tan}
    finally:
        flint.ctx.prec = saved
    return ms, below, above, truth


def _assert_encloses(lo, hi, true_values, what, value_range=(-np.inf, np.inf)):
    """[lo, hi] is a real interval holding the value, known to within one float step either way
    (and within ``value_range``, the function's range)."""
    lo, hi = np.asarray(lo), np.asarray(hi)
    assert not np.isnan(lo).any() and not np.isnan(hi).any(), what
    assert (lo <= hi).all(), f"{what}: inverted enclosure"
    below_truth = np.maximum(np.nextafter(true_values, -np.inf), value_range[0])
    above_truth = np.minimum(np.nextafter(true_values, np.inf), value_range[1])
    missed = ~((lo <= below_truth) & (above_truth <= hi))
    assert not missed.any(), f"{what}: {int(missed.sum())} enclosures miss, e.g. index {np.nonzero(missed)[0][:5]}"


def _affine_tan(pts_lo, pts_hi):
    prog = compile_program((x,), [sp.tan(x)], {})
    lo, hi = torch.tensor(pts_lo, dtype=F64)[:, None], torch.tensor(pts_hi, dtype=F64)[:, None]
    (out,) = eval_affine(prog, {}, lo, hi, None, None, prog.outputs)
    return out[0].numpy(), out[1].numpy()


def _poles(neighbours):
    ms, below, above, truth = neighbours
    odd = ms % 2 != 0
    return below[odd], above[odd], truth["below"]["tan"][odd], truth["above"]["tan"][odd]


@pytest.mark.slow
def test_tan_next_to_every_pole_encloses_the_truth_interval_path(neighbours):
    below, above, t_below, t_above = _poles(neighbours)
    assert len(below) == 2 * 10**5          # every k in [-10**5, 10**5)
    for pts, truth, side in ((below, t_below, "below"), (above, t_above, "above")):
        p = torch.tensor(pts, dtype=F64)
        lo, hi = interval.i_tan((p, p))
        _assert_encloses(lo.numpy(), hi.numpy(), truth, f"interval tan just {side} a pole")


@pytest.mark.slow
def test_tan_next_to_every_pole_encloses_the_truth_affine_path(neighbours):
    below, above, t_below, t_above = _poles(neighbours)
    for pts, truth, side in ((below, t_below, "below"), (above, t_above, "above")):
        lo, hi = _affine_tan(pts, pts)
        _assert_encloses(lo, hi, truth, f"affine tan just {side} a pole")


@pytest.mark.slow
def test_boxes_holding_a_pole_give_the_whole_line(neighbours):
    below, above, t_below, t_above = _poles(neighbours)
    for a, b in ((below, above), (below, below + 1e-3), (above - 1e-3, above)):
        lo, hi = interval.i_tan((torch.tensor(a, dtype=F64), torch.tensor(b, dtype=F64)))
        assert bool((lo == -INF).all() and (hi == INF).all())
    lo, hi = _affine_tan(below, above)
    _assert_encloses(lo, hi, t_below, "affine tan over a pole (left end)")
    _assert_encloses(lo, hi, t_above, "affine tan over a pole (right end)")


@pytest.mark.slow
def test_tan_stays_finite_and_tight_away_from_poles(neighbours):
    below, _above, _tb, _ta = _poles(neighbours)
    p = torch.tensor(below - 1e-3, dtype=F64)
    lo, hi = interval.i_tan((p, p))
    assert bool(torch.isfinite(lo).all() and torch.isfinite(hi).all())
    assert bool(((hi - lo) <= 1e-12 * hi.abs()).all())


def test_half_pi_float_bracket_is_rigorous():
    saved = flint.ctx.prec
    flint.ctx.prec = TRUTH_PREC
    try:
        assert flint.arb(interval.HALF_PI_DN) < flint.arb.pi() / 2 < flint.arb(interval.HALF_PI_UP)
    finally:
        flint.ctx.prec = saved


@pytest.mark.slow
def test_every_sin_cos_extremum_next_to_a_float_is_found(neighbours):
    ms, below, above, truth = neighbours
    lo_t, hi_t = torch.tensor(below, dtype=F64), torch.tensor(above, dtype=F64)
    m4 = torch.tensor(ms % 4)
    for residue in range(4):
        hit = interval._contains_half_pi_multiple(lo_t, hi_t, residue, 4)
        assert bool(hit[m4 == residue].all()), residue
    sin = interval.i_sin((lo_t, hi_t))
    cos = interval.i_cos((lo_t, hi_t))
    assert bool((sin[1][m4 == 1] == 1.0).all() and (sin[0][m4 == 3] == -1.0).all())
    assert bool((cos[1][m4 == 0] == 1.0).all() and (cos[0][m4 == 2] == -1.0).all())
    for pts, side in ((below, "below"), (above, "above")):
        p = torch.tensor(pts, dtype=F64)
        for fn, name in ((interval.i_sin, "sin"), (interval.i_cos, "cos")):
            lo, hi = fn((p, p))
            _assert_encloses(lo.numpy(), hi.numpy(), truth[side][name], f"{name} just {side} m pi/2", (-1.0, 1.0))


def test_reported_tan_reproducer_is_not_proved():
    lo = 70.68583470577035          # the largest float below pi/2 + 22 pi: tan(lo) ~ +1.02e15
    ob = Obligation("pole", "local", (x,), {x: (F(lo), F(lo) + F(1, 1000))}, (), sp.tan(x), F(0))
    assert prove(ob, FAST).status != "PROVED"
    assert sup(ob, 1.0, FAST).upper >= 1.02e15


def test_true_claim_next_to_a_pole_is_not_refuted():
    x0 = 70.58583470577037           # x0 + 1/10 lies ~2e-14 above the pole: tan ~ -4.5e13
    ob = Obligation("pole2", "local", (x,), {x: (F(x0), F(x0))}, (), sp.tan(x + sp.Rational(1, 10)),
                    F(-4 * 10**13))
    assert prove(ob, FAST).status != "REFUTED"


def test_separable_goal_with_a_pole_is_not_proved():
    lo = 70.68583470577035
    box = {x: (F(lo), F(lo) + F(1, 1000)), y: (F(1), F(2)), z: (F(1), F(2))}
    ob = Obligation("pole3", "local", (x, y, z), box, (), sp.tan(x) * y * z, F(0))
    assert prove(ob, FAST).status != "PROVED"


def test_inverted_or_nan_enclosures_become_the_whole_line():
    lo = torch.tensor([1.0e15, math.nan, 0.0, INF, -INF, -1.0, -INF, 2.0], dtype=F64)
    hi = torch.tensor([-999.99, 1.0, math.nan, INF, -INF, 1.0, INF, 2.0], dtype=F64)
    slo, shi = sanitize(lo, hi)
    assert slo[:5].eq(-INF).all() and shi[:5].eq(INF).all()
    assert slo[5:].tolist() == [-1.0, -INF, 2.0] and shi[5:].tolist() == [1.0, INF, 2.0]


def test_an_inverted_node_enclosure_never_proves(monkeypatch):
    def inverted_tan(a):          # a broken operation: [tan(hi) + 1, tan(lo) - 1], unsanitized
        return torch.tan(a[1]) + 1.0, torch.tan(a[0]) - 1.0
    monkeypatch.setitem(interval.UNARY_I, "tan", inverted_tan)
    ob = Obligation("inv", "local", (x,), {x: (F(0), F(1))}, (), sp.tan(x), F(0))   # false: tan(1) > 0
    ev = Evaluator(ob)
    goal, _cons, _miss = ev.enclose(ev.root_lo[None], ev.root_hi[None])
    assert bool(goal[0] <= goal[1])
    assert prove(ob, VerifierOptions(max_boxes=2000)).status != "PROVED"


@pytest.mark.parametrize("goal,box,true_max", [
    (sp.tan(x), (F(0), F(1)), lambda: flint.arb(1).tan()),
    (sp.sin(x), (F(2000) * F(math.pi) + F(3, 2), F(2000) * F(math.pi) + F(8, 5)), lambda: flint.arb(1)),
], ids=["tan_at_box_end", "sin_far_interior_extremum"])
def test_claim_false_by_1e_12_is_not_proved(goal, box, true_max):
    saved = flint.ctx.prec
    flint.ctx.prec = TRUTH_PREC
    try:
        bound = F(float(true_max().mid())) - F(1, 10**12)     # max - 1e-12, to within 1e-16
    finally:
        flint.ctx.prec = saved
    ob = Obligation("tight", "local", (x,), {x: box}, (), goal, bound)
    r = prove(ob, FAST)
    assert r.status != "PROVED"
    if r.status == "REFUTED":
        assert confirms_violation(ob, [r.counterexample["x"]], bound)


def test_unconfirmed_refutation_becomes_unknown(monkeypatch):
    ob = Obligation("fake", "local", (x,), {x: (F(0), F(1))}, (), x * x, F(2))   # true: x^2 <= 2

    def lying_point_values(self, pts):    # a torch point evaluation that is wrong (goal = 10)
        ones = torch.ones(pts.shape[0], dtype=F64)
        return (10.0 * ones, 10.0 * ones), torch.ones(pts.shape[0], dtype=torch.bool)
    monkeypatch.setattr(Evaluator, "point_values", lying_point_values)
    monkeypatch.setattr(Evaluator, "interval_closed", None, raising=False)
    monkeypatch.setattr(Evaluator, "enclose", lambda self, lo, hi, **kw: (
        (torch.full((lo.shape[0],), -INF, dtype=F64), torch.full((lo.shape[0],), INF, dtype=F64)), [],
        torch.zeros(lo.shape[0], dtype=torch.long)) + ((torch.zeros_like(lo),) if kw.get("want_grad") else ()))
    r = prove(ob, VerifierOptions(max_boxes=64))
    assert r.status == "UNKNOWN" and "ball arithmetic" in r.reason
    s = sup(Obligation("fake_sup", "local", (x,), {x: (F(0), F(1))}, (), x * x, None), 1e-3,
            VerifierOptions(max_boxes=64))
    assert s.lower <= 1.0                       # the lying value 10 is not reported


def test_confirmation_accepts_true_and_rejects_false_violations():
    ob = Obligation("c", "local", (x, y), {x: (F(0), F(1)), y: (F(0), F(1))},
                    (Constraint(x + y, hi=F(1)),), sp.tan(x) - y, F(1, 2))
    assert confirms_violation(ob, [0.9, 0.0], F(1, 2))             # tan(0.9) ~ 1.26 > 1/2
    assert not confirms_violation(ob, [0.1, 0.0], F(1, 2))         # goal below the bound
    assert not confirms_violation(ob, [0.9, 0.5], F(1, 2))         # outside the region
    assert not confirms_violation(ob, [1.5, 0.0], F(1, 2))         # outside the box
    pole = 70.68583470577035
    ob2 = Obligation("c2", "local", (x,), {x: (F(pole), F(pole + 1))}, (), sp.tan(x), F(0))
    assert confirms_violation(ob2, [pole], F(0))                    # tan ~ +1.02e15 there
    assert not confirms_violation(ob2, [math.nextafter(pole, 100.0)], F(0))


def test_arb_ball_over_a_pole_is_not_finite_and_passes_no_test():
    from cvnl_lang.verify.arb.evaluate import BoxEvaluator
    from cvnl_lang.verify.arb.recheck import RETRY_PRECISIONS, _leaf_passes, _test_box
    from cvnl_lang.verify.arb.evaluate import PREC
    lo = 70.68583470577035
    ob = Obligation("arb", "local", (x,), {x: (F(lo), F(lo) + F(1, 1000))}, (), sp.tan(x), F(0))
    saved = flint.ctx.prec
    try:
        X, _ = BoxEvaluator(ob.variables, [lo], [lo + 1e-3], {}).eval(sp.tan(x))
        assert not X.is_finite() and not bool(X <= 0) and not bool(X > 0)
        assert not _test_box(ob, [lo], [lo + 1e-3], 0, F(10**20), PREC)
        for prec in RETRY_PRECISIONS:   # no precision makes a pole finite
            assert not _test_box(ob, [lo], [lo + 1e-3], 0, F(10**20), prec)
        assert not _leaf_passes(ob, [lo], [lo + 1e-3], 0, F(10**20))
        X, _ = BoxEvaluator(ob.variables, [lo], [lo], {}).eval(sp.tan(x))
        assert X.is_finite() and bool(X > 1.02e15) and bool(X < 1.03e15)
    finally:
        flint.ctx.prec = saved
