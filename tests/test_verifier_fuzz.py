"""Soundness fuzz of the built-in verifier's enclosures: every enclosure (value and grad V . f, and
random polynomial / elementary expressions) must contain the values at sampled points and corners.
Size: >= 100,000 (box, function) pairs at CVNL_FUZZ_SCALE=1 (the default)."""
from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
import torch

from cvnl_lang.compiler.obligation import Constraint
from cvnl_lang.verify.builtin.evaluator import Evaluator
from test_verifier_helpers import FUZZ_SCALE, box_of, mlp_value_grad, obligation, random_mlp, random_poly

torch.set_num_threads(1)
X1, X2, X3 = sp.symbols("S1.x1 S1.x2 S1.x3", real=True)
SAMPLES = 6


def _boxes(rng, B, n, span=(2.5, 5.5)):
    span = np.array(span[:n] if len(span) >= n else list(span) + [2.0] * (n - len(span)))
    width = 10.0 ** rng.uniform(-4, 0.3, size=(B, 1)) * span
    c = rng.uniform(-span, span, size=(B, n))
    lo = c - width * rng.uniform(0, 1, size=(B, n))
    hi = c + width * rng.uniform(0, 1, size=(B, n))
    return torch.tensor(lo), torch.tensor(hi)


def _points(lo, hi, rng):
    B, n = lo.shape
    u = torch.tensor(rng.uniform(0, 1, size=(SAMPLES, B, n)))
    corners = torch.tensor(np.array(np.meshgrid(*[[0.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T)
    u = torch.cat([u, corners[:, None, :].expand(-1, B, n)])
    return lo + u * (hi - lo)                                   # [S, B, n]


def _contains(enc, vals, tol=1e-12):
    lo, hi = enc
    slack = tol * (1 + vals.abs())
    return bool(((vals >= lo - slack) & (vals <= hi + slack)).all())


@pytest.mark.parametrize("hidden,seed", [((20, 20), 1), ((30, 30), 2), ((10, 10, 10), 3)])
def test_mlp_value_and_lie_enclosures(hidden, seed):
    rng = np.random.default_rng(seed)
    B = int(17_000 * FUZZ_SCALE)
    pairs = 0
    for rep in range(2):
        nf = random_mlp("V_S1", (X1, X2), hidden, rng, scale=1.0 + rep)
        mu = sp.Rational(int(rng.integers(5, 25)), 10)
        f = (-X2, X1 - mu * (1 - X1 ** 2) * X2)
        g = nf.gradient()
        lie = g[0] * f[0] + g[1] * f[1]
        ob = obligation(lie, (X1, X2), box_of((X1, X2), -3, 6), 0, (Constraint(nf.applied(), hi=1),),
                        {"V_S1": nf})
        ev = Evaluator(ob)
        lo, hi = _boxes(rng, B // 2, 2)
        # the second network is enclosed by the affine pass alone (no interval intersection)
        goal, cons, _ = ev.enclose(lo, hi, refine_all=True, skip_interval=rep == 1)
        pts = _points(lo, hi, rng)
        v, gr = mlp_value_grad(nf, pts.reshape(-1, 2))
        x1, x2 = pts.reshape(-1, 2)[:, 0], pts.reshape(-1, 2)[:, 1]
        lv = gr[:, 0] * (-x2) + gr[:, 1] * (x1 - float(mu) * (1 - x1 ** 2) * x2)
        S = pts.shape[0]
        assert _contains(cons[0], v.reshape(S, -1)), "V enclosure misses a sample"
        assert _contains(goal, lv.reshape(S, -1)), "grad V . f enclosure misses a sample"
        # the enclosures must also be informative (not everything infinite)
        assert bool(torch.isfinite(goal[1]).all())
        pairs += 2 * lo.shape[0]
    assert pairs >= int(34_000 * FUZZ_SCALE) - 4


def _np_eval(expr, syms, pts):
    f = sp.lambdify(syms, expr, modules="numpy")
    return torch.as_tensor(np.array(np.broadcast_to(f(*[pts[..., k].numpy() for k in range(len(syms))]), pts.shape[:-1])))


@pytest.mark.parametrize("n,seed", [(2, 11), (3, 12), (4, 13)])
def test_polynomial_vector_field_enclosures(n, seed):
    rng = np.random.default_rng(seed)
    syms = sp.symbols(" ".join(f"S1.x{k + 1}" for k in range(n)), real=True)
    B = int(4_000 * FUZZ_SCALE)
    for rep in range(2):
        fields = [random_poly(syms, 3, rng) for _ in range(n)]
        Vq = sum((k + 1) * s ** 2 for k, s in enumerate(syms)) + syms[0] * syms[-1] / 2
        lie = sp.expand(sum(sp.diff(Vq, s) * fk for s, fk in zip(syms, fields)))
        outs = [lie] + fields
        ob = obligation(outs[0], syms, box_of(syms, -3, 3), 0, tuple(Constraint(e, hi=0) for e in outs[1:]))
        ev = Evaluator(ob)
        lo, hi = _boxes(rng, B, n, (3.0,) * n)
        goal, cons, _ = ev.enclose(lo, hi, refine_all=True, skip_interval=rep == 1)
        pts = _points(lo, hi, rng)
        for enc, e in zip([goal] + cons, outs):
            assert _contains(enc, _np_eval(e, syms, pts), tol=1e-11)


ELEMENTARY = [
    lambda x, y: sp.sin(3 * x) * sp.exp(y / 2) - sp.cos(x * y),
    lambda x, y: sp.tanh(x - 2 * y) ** 3 + sp.sqrt(x ** 2 + y ** 2 + 1),
    lambda x, y: sp.log(x ** 2 + 1) / (y ** 2 + 2) + sp.Abs(x - y),
    lambda x, y: sp.tan(x / 4) * y - x ** 5 / 7 + y ** -2 * 0 + sp.Rational(1, 3) * x * y,
    lambda x, y: sp.exp(-x ** 2) * sp.sin(y) ** 2 + (x ** 2 + 1) ** sp.Rational(3, 2),
]


@pytest.mark.parametrize("k", range(len(ELEMENTARY)))
def test_elementary_enclosures(k):
    rng = np.random.default_rng(100 + k)
    x, y = X1, X2
    e = ELEMENTARY[k](x, y)
    ob = obligation(e, (x, y), box_of((x, y), -3, 3), 0)
    ev = Evaluator(ob)
    B = int(3_000 * FUZZ_SCALE)
    lo, hi = _boxes(rng, B, 2, (3.0, 3.0))
    pts = _points(lo, hi, rng)
    vals = _np_eval(e, (x, y), pts)
    for skip in (False, True):
        goal, _, _ = ev.enclose(lo, hi, refine_all=True, skip_interval=skip)
        assert _contains(goal, vals, tol=1e-11)
