"""The built-in verifier's fast paths give the enclosures of the plain formulas they replace
(issue 29): slice sums, the one-reduction sanitize check, mid_rad's merged rounding, the
forward-only network pass where no gradient is read, and the slopes-on-axis-1 layout."""
from __future__ import annotations

import math

import numpy as np
import sympy as sp
import torch

from cvnl_lang.verify.builtin import affine, interval
from cvnl_lang.verify.builtin.evaluator import Evaluator
from cvnl_lang.verify.builtin.malloc import keep_freed_memory
from cvnl_lang.verify.builtin.rounding import INF, mid_rad, sanitize, up

from test_verifier_helpers import box_of, obligation, random_mlp

X1, X2 = sp.symbols("x1 x2", real=True)
SPECIAL = [-INF, -3.0, -1.0, -0.0, 0.0, 5e-324, 2.0, INF, math.nan]


def _pairs():
    v = torch.tensor(SPECIAL, dtype=torch.float64)
    lo, hi = torch.meshgrid(v, v, indexing="ij")
    return lo.reshape(-1), hi.reshape(-1)


def _same(a, b):
    return torch.equal(torch.nan_to_num(a, nan=7.5), torch.nan_to_num(b, nan=7.5))


def test_sanitize_fast_path_agrees_with_the_mask_on_every_special_pair():
    lo, hi = _pairs()
    bad = ~((lo <= hi) & (lo < INF) & (hi > -INF))
    want = torch.where(bad, -INF, lo), torch.where(bad, INF, hi)
    got = sanitize(lo, hi)
    assert _same(got[0], want[0]) and _same(got[1], want[1])
    ok = ~bad                                       # and a batch of valid ones is returned as is
    vlo, vhi = sanitize(lo[ok], hi[ok])
    assert _same(vlo, lo[ok]) and _same(vhi, hi[ok])
    assert bool(bad.any()) and bool(ok.any())


def test_mid_rad_equals_the_three_step_rounding():
    lo, hi = _pairs()
    ok = lo <= hi
    lo, hi = lo[ok], hi[ok]
    m = lo * 0.5 + hi * 0.5
    m = torch.where(torch.isfinite(m), m, 0.0)
    r = up(torch.maximum(up(hi - m), up(m - lo)))
    gm, gr = mid_rad(lo, hi)
    assert _same(gm, m) and _same(gr, r)
    assert bool((gm - gr <= lo).all()) and bool((gm + gr >= hi).all())


def test_slice_sums_match_the_reductions():
    g = torch.Generator().manual_seed(3)
    for n in (0, 1, 2, 3, affine.SLICE_SUM_MAX + 2):
        x = torch.rand(50, n, 7, generator=g, dtype=torch.float64)
        h = torch.rand(50, n, 1, generator=g, dtype=torch.float64)
        assert torch.allclose(affine.sum_slopes(x), x.sum(1), rtol=1e-15, atol=0)
        assert torch.allclose(affine.dot_h(x, h), (x * h).sum(1), rtol=1e-15, atol=0)
        if n <= 2:   # one or two terms: the same float
            assert torch.equal(affine.dot_h(x, h), (x * h).sum(1))


def test_an_infinite_radius_gives_an_infinite_range():
    # nan_to_num without posinf made it the largest float: a finite range for an unbounded form
    a = affine.Aff(torch.tensor([1.0]), torch.zeros(1, 2, dtype=torch.float64), torch.tensor([INF]))
    lo, hi = affine.a_range(a, torch.ones(1, 2, dtype=torch.float64))
    assert lo.item() == -INF and hi.item() == INF


def test_i_mul_nan_product_and_powi_enclose_samples():
    lo, hi = _pairs()
    ok = (lo <= hi) & torch.isfinite(lo) & torch.isfinite(hi)
    a = (lo[ok], hi[ok])
    p = interval.i_mul(a, a)
    s = interval.i_powi(a, 2)
    for t in np.linspace(0, 1, 11):
        x = a[0] + (a[1] - a[0]) * float(t)
        assert bool(((p[0] <= x * x) & (x * x <= p[1])).all())
        assert bool(((s[0] <= x * x) & (x * x <= s[1])).all())
    z = (torch.tensor([-1.0]), torch.tensor([0.0]))
    w = (torch.tensor([1.0]), torch.tensor([INF]))
    nl, nh = interval.i_mul(z, w)                      # 0 * inf is NaN: no enclosure
    assert nl.item() == -INF and nh.item() == INF


def test_value_only_programs_skip_the_backward_pass_with_the_same_enclosures():
    nf = random_mlp("V_S1", (X1, X2), (6, 6), np.random.default_rng(2))
    V = nf.applied()
    box = box_of((X1, X2), -2, 2)
    ev_v = Evaluator(obligation(-V, (X1, X2), box, None, (), {"V_S1": nf}))
    ev_g = Evaluator(obligation(-V + X1 * nf.gradient()[0], (X1, X2), box, None, (), {"V_S1": nf}))
    mlp_v = next(i for i, nd in enumerate(ev_v.prog.nodes) if nd.op == "mlp")
    mlp_g = next(i for i, nd in enumerate(ev_g.prog.nodes) if nd.op == "mlp")
    assert not ev_v.prog.grad_used(mlp_v) and ev_g.prog.grad_used(mlp_g)
    c = torch.tensor(np.random.default_rng(5).uniform(-1.9, 1.9, size=(64, 2)))
    lo, hi = c - 0.05, c + 0.05
    vals, states = interval.eval_intervals(ev_v.prog, ev_v.weights, lo, hi)
    assert "grad" not in states[mlp_v]
    full = interval.i_mlp(ev_v.weights[mlp_v], (lo, hi), need_grad=True)
    assert torch.equal(full["V"][0], states[mlp_v]["V"][0]) and torch.equal(full["V"][1], states[mlp_v]["V"][1])
    m, h = mid_rad(lo, hi)
    x = affine.Aff(m, torch.eye(2, dtype=lo.dtype).expand(64, 2, 2).clone(), torch.zeros(64, 2, dtype=lo.dtype))
    fwd = affine.a_mlp(ev_v.weights[mlp_v], x, states[mlp_v], h, need_grad=False)
    both = affine.a_mlp(ev_v.weights[mlp_v], x, full, h, need_grad=True)
    assert set(fwd) == {"V"}
    for k in ("c", "g", "r"):
        assert torch.equal(getattr(fwd["V"], k), getattr(both["V"], k))


def test_vector_forms_keep_the_variables_on_axis_1():
    # a linear map of the identity form is the map's matrix itself: g[b, k, i] = W[i, k]
    W = torch.tensor([[1.0, 2.0], [3.0, -4.0], [0.5, 0.0]], dtype=torch.float64)
    x = affine.Aff(torch.zeros(5, 2, dtype=torch.float64), torch.eye(2, dtype=torch.float64).expand(5, 2, 2).clone(),
                   torch.zeros(5, 2, dtype=torch.float64))
    z = affine.a_linear(W, None, x, affine.vector_h(torch.ones(5, 2, dtype=torch.float64)))
    assert z.g.shape == (5, 2, 3) and torch.equal(z.g[0], W.T)
    picked = affine._pick(z, 1)
    assert torch.equal(picked.g[0], W[1])


def test_keep_freed_memory_is_idempotent():
    first = keep_freed_memory()
    assert keep_freed_memory() is True and isinstance(first, bool)
