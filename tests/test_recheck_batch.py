"""The batched arb evaluation of the re-check: its enclosures contain every sampled value (networks,
their partial and directional derivatives, arithmetic and functions, leaves from points to wide
boxes), its leaf tests agree with the claims, and it closes the leaves of genuine certificates."""
from __future__ import annotations

import json
from fractions import Fraction as F

import flint
import numpy as np
import pytest
import sympy as sp
import torch

from cvnl_lang.compiler.obligation import Constraint
from cvnl_lang.verify.arb import recheck_certificate
from cvnl_lang.verify.arb import forms
from cvnl_lang.verify.arb.compiled import Program, passes
from cvnl_lang.verify.arb.leafbatch import closed_leaves
from cvnl_lang.verify.bnb_format import leaf_boxes, leaf_tests
from cvnl_lang.verify.builtin import prove, sup
from test_verifier_helpers import box_of, mlp_value_grad, obligation, random_mlp

x, y = sp.symbols("S1.x1 S1.x2", real=True)
MU = sp.Rational(5, 4)


def _boxes(rng, count, scale):
    """Leaf boxes inside [-2, 2]^2 of widths from 0 (points) up to ``scale``."""
    widths = scale * rng.random((count, 2)) ** 3
    widths[: count // 8] = 0.0
    lo = rng.uniform(-2, 2 - widths)
    return lo, lo + widths


def _samples(rng, lo, hi, k=64):
    """k points of each box: its corners, its centre and uniform points."""
    t = np.vstack([[[0, 0], [0, 1], [1, 0], [1, 1], [0.5, 0.5]], rng.random((k - 5, 2))])
    return lo[:, None, :] + (hi - lo)[:, None, :] * t[None, :, :]


def _net_values(nf, pts):
    P = torch.as_tensor(pts.reshape(-1, 2))
    v, g = mlp_value_grad(nf, P)
    shape = pts.shape[:2]
    return v.numpy().reshape(shape), g[:, 0].numpy().reshape(shape), g[:, 1].numpy().reshape(shape)


def _assert_encloses(form, values, label):
    lo = np.array([float(b.lower()) for b in form.lower()])
    hi = np.array([float(b.upper()) for b in form.upper()])
    scale = 1e-12 * (1 + np.abs(values).max())   # the samples are float64 evaluations
    assert np.all(values.min(axis=1) >= lo - scale), label
    assert np.all(values.max(axis=1) <= hi + scale), label
    return hi - lo


@pytest.mark.parametrize("hidden,scale,seed", [((8, 8), 1.0, 0), ((30, 30), 1.0, 1), ((30, 30), 3.0, 2),
                                               ((16,), 2.0, 3), ((6, 6, 6), 1.5, 4)])
def test_network_value_and_derivatives_are_enclosed(hidden, scale, seed):
    rng = np.random.default_rng(seed)
    nf = random_mlp("V_S1", (x, y), hidden, rng, scale=scale)
    lo, hi = _boxes(rng, 96, 1.0)
    pts = _samples(rng, lo, hi)
    v, dx, dy = _net_values(nf, pts)
    f1, f2 = -pts[..., 1], pts[..., 0] - float(MU) * (1 - pts[..., 0] ** 2) * pts[..., 1]
    V = nf.applied()
    exprs = {"V": (V, v), "dV/dx": (sp.Derivative(V, x), dx), "dV/dy": (sp.Derivative(V, y), dy),
             "lie": (sp.Derivative(V, x) * (-y) + sp.Derivative(V, y) * (x - MU * (1 - x ** 2) * y), dx * f1 + dy * f2),
             "V^2 - V": (V ** 2 - V, v ** 2 - v)}
    batch = forms.Batch(lo, hi)
    for label, (e, values) in exprs.items():
        width = _assert_encloses(Program(e, (x, y), {"V_S1": nf}).run(batch), values, label)
        assert np.all(np.isfinite(width))
        if label == "V":    # point leaves are enclosed tightly (only rounding)
            assert np.all(width[: len(lo) // 8] < 1e-20)


def test_network_of_expressions_is_enclosed():
    """V applied to arguments that are not plain symbols."""
    rng = np.random.default_rng(5)
    nf = random_mlp("V_S1", (x, y), (10, 10), rng)
    lo, hi = _boxes(rng, 64, 0.5)
    pts = _samples(rng, lo, hi)
    a, b = 2 * pts[..., 0] - pts[..., 1], pts[..., 0] * pts[..., 1]
    v, _, _ = _net_values(nf, np.stack([a, b], axis=-1))
    e = sp.Function("V_S1")(2 * x - y, x * y) + sp.Rational(1, 3)
    _assert_encloses(Program(e, (x, y), {"V_S1": nf}).run(forms.Batch(lo, hi)), v + 1 / 3, "V(2x - y, xy)")


@pytest.mark.parametrize("expr,fn", [
    (x ** 3 - 2 * x * y + sp.sin(y) / 4, lambda a, b: a ** 3 - 2 * a * b + np.sin(b) / 4),
    (sp.exp(-x ** 2) * sp.cos(3 * y), lambda a, b: np.exp(-a ** 2) * np.cos(3 * b)),
    (sp.Abs(x - y) + sp.tanh(2 * x), lambda a, b: np.abs(a - b) + np.tanh(2 * a)),
    (sp.log(1 + x ** 2) - sp.sqrt(y ** 2 + 1), lambda a, b: np.log(1 + a ** 2) - np.sqrt(b ** 2 + 1)),
    ((x ** 2 + 1) ** -2 + sp.pi * y - sp.E, lambda a, b: (a ** 2 + 1) ** -2 + np.pi * b - np.e),
    (sp.tan(x / 4) * y ** 4, lambda a, b: np.tan(a / 4) * b ** 4),
    (sp.Float(0.1) * x ** 5 * y - 7, lambda a, b: 0.1 * a ** 5 * b - 7),
])
def test_arithmetic_and_functions_are_enclosed(expr, fn):
    rng = np.random.default_rng(6)
    lo, hi = _boxes(rng, 128, 1.5)
    pts = _samples(rng, lo, hi)
    _assert_encloses(Program(expr, (x, y), {}).run(forms.Batch(lo, hi)), fn(pts[..., 0], pts[..., 1]), str(expr))


def test_off_domain_gives_no_enclosure():
    """log and negative powers over boxes reaching 0: NaN, so no leaf test can pass on them."""
    lo, hi = np.array([[-1.0, 0.0], [0.5, 0.5]]), np.array([[1.0, 1.0], [1.0, 1.0]])
    for e in (sp.log(x), 1 / x, sp.sqrt(x)):
        f = Program(e, (x, y), {}).run(forms.Batch(lo, hi))
        assert not f.upper()[0].is_finite()
        assert f.upper()[1].is_finite()


@pytest.fixture(scope="module")
def band_case():
    rng = np.random.default_rng(9)
    nf = random_mlp("V_S1", (x, y), (12, 12), rng)
    g = nf.gradient()
    lie = g[0] * (-y) + g[1] * (x - MU * (1 - x ** 2) * y)
    ob = obligation(lie, (x, y), box_of((x, y), -1, 1), None,
                    (Constraint(nf.applied(), lo=F(-2), hi=F(1, 3)),), {"V_S1": nf}, oid="band.S1")
    s = sup(ob, 1e-3)
    ob = ob.with_bound(F(s.upper))
    r = prove(ob)
    assert r.status == "PROVED"
    return ob, r.certificate


def test_batch_closes_the_leaves_of_a_genuine_certificate(band_case):
    ob, cert = band_case
    boxes, tests = leaf_boxes(cert), leaf_tests(cert)
    for t in sorted(set(tests.tolist())):
        closed = closed_leaves(ob, boxes[tests == t], t, F(cert["bound"]))
        assert closed.mean() > 0.99, (t, closed.mean())
    ok, details = recheck_certificate(ob, json.loads(json.dumps(cert)))
    assert ok and details["leaves_scalar"] <= 0.01 * details["leaves"]


@pytest.mark.slow
def test_batch_does_not_close_a_false_claim(band_case):
    """Below the certified bound some leaf must fail; the batch test never closes a leaf whose
    goal exceeds the bound at a sampled point."""
    ob, cert = band_case
    boxes, tests = leaf_boxes(cert), leaf_tests(cert)
    goal_boxes = boxes[tests == 0]
    nf = ob.functions["V_S1"]
    rng = np.random.default_rng(7)
    pts = _samples(rng, goal_boxes[:, 0::2], goal_boxes[:, 1::2], k=32)
    _, dx, dy = _net_values(nf, pts)
    lie = dx * -pts[..., 1] + dy * (pts[..., 0] - float(MU) * (1 - pts[..., 0] ** 2) * pts[..., 1])
    top = lie.max(axis=1)
    claim = F(float(np.quantile(top, 0.9)))
    closed = closed_leaves(ob, goal_boxes, 0, claim)
    assert not closed[top > float(claim)].any()
    assert closed.any()
    assert not recheck_certificate(ob.with_bound(claim), {**cert, "bound": f"{claim.numerator}/{claim.denominator}"})[0]


def test_wide_leaves_are_closed_by_bisection():
    """A leaf too wide for one enclosure is shown on its halves (the claim is true, with room)."""
    rng = np.random.default_rng(8)
    nf = random_mlp("V_S1", (x, y), (10, 10), rng)
    grid = np.linspace(-0.25, 0.25, 201)
    pts = np.stack(np.meshgrid(grid, grid), -1).reshape(1, -1, 2)
    top = float(_net_values(nf, pts)[0].max())
    ob = obligation(nf.applied(), (x, y), box_of((x, y), -0.25, 0.25), None, (), {"V_S1": nf}, oid="wide.S1")
    root = np.array([[-0.25, 0.25, -0.25, 0.25]])
    program = Program(ob.goal, ob.variables, ob.functions)
    assert not passes(program, root[:, 0::2], root[:, 1::2], None, flint.arb(top + 0.05))[0]
    assert closed_leaves(ob, root, 0, F(top + 0.05))[0]
    assert not closed_leaves(ob, root, 0, F(top - 0.001))[0]
