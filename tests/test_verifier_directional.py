"""Lie derivatives grad V . f as one directional derivative (compiler/directional.py): the pattern is
recognised exactly, both back ends enclose it soundly, and it is tighter than summing the partials
(the reason it exists). The sampling fuzz of test_verifier_fuzz covers the same node on more boxes."""
from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
import torch

from cvnl_lang.compiler.directional import split_directional
from cvnl_lang.verify.arb.evaluate import BoxEvaluator
from cvnl_lang.verify.builtin import affine, interval
from cvnl_lang.verify.builtin.evaluator import Evaluator
from cvnl_lang.verify.builtin.program import compile_program
from test_verifier_helpers import box_of, mlp_value_grad, obligation, random_mlp

torch.set_num_threads(1)
X1, X2 = sp.symbols("S1.x1 S1.x2", real=True)
MU = sp.Rational(5, 4)
F = (-X2, X1 - MU * (1 - X1 ** 2) * X2)


def _lie(nf, extra=0):
    g = nf.gradient()
    return g[0] * F[0] + g[1] * F[1] + extra


def test_split_groups_a_lie_derivative_and_keeps_the_rest():
    nf = random_mlp("V_S1", (X1, X2), (4, 4), np.random.default_rng(0))
    e = _lie(nf, extra=X1 ** 2 + 3 * nf.gradient()[0] * nf.applied())
    groups, rest = split_directional(e)
    assert len(groups) == 1 and groups[0][0] == nf.applied()
    total = sum((c * d for c, d in zip(groups[0][1], nf.gradient())), sp.Integer(0)) + sp.Add(*rest)
    assert sp.expand(total - e) == 0      # exactly the same sum
    # one partial alone is not a group (nothing to gain): it stays a plain term
    groups, rest = split_directional(X1 * nf.gradient()[0] + X2)
    assert groups == [] and len(rest) == 2


def test_program_has_one_directional_node():
    nf = random_mlp("V_S1", (X1, X2), (4, 4), np.random.default_rng(1))
    prog = compile_program((X1, X2), [_lie(nf)], {"V_S1": nf})
    assert [nd.op for nd in prog.nodes].count("mlp_dir") == 1
    assert prog.nodes[prog.outputs[0]].op == "mlp_dir"


def _forms(ev, lo, hi):
    """The mlp state and the direction's forms and enclosures of ev's goal (an mlp_dir node)."""
    vals, states = interval.eval_intervals(ev.prog, ev.weights, lo, hi)
    m, h = affine.mid_rad(lo, hi)
    B, n = lo.shape
    x = affine.Aff(m, torch.eye(n, dtype=lo.dtype).expand(B, n, n).clone(), torch.zeros(B, n, dtype=lo.dtype))
    node = ev.prog.nodes[ev.prog.outputs[0]]
    st = affine.a_mlp(ev.weights[node.args[0]], x, states[node.args[0]], h)
    forms: list = []
    affine.eval_affine(ev.prog, ev.weights, lo, hi, vals, states, list(node.args[1:]), forms)
    t = affine.stack_forms(forms)
    Xt = tuple(torch.stack([affine.a_range(f, h)[j] for f in forms], 1) for j in (0, 1))
    return ev.weights[node.args[0]], st, t, Xt, affine.a_range(st["grad"], affine.vector_h(h)), h


def test_push_forward_is_exact_along_an_invariant_direction():
    # V depends on x1 + x2 only, so grad V . (1, -1) = 0: the push forward gets (almost) exactly 0,
    # the partials summed do not (their remainders add up although the partials cancel)
    rng = np.random.default_rng(4)
    nf = random_mlp("V_S1", (X1, X2), (10, 10, 10), rng, scale=2.0)
    W0, b0 = nf.layers[0]
    W0 = np.repeat(W0[:, :1], 2, axis=1)           # every first-layer row is a multiple of (1, 1)
    nf = type(nf)(nf.name, nf.inputs, ((W0, b0),) + tuple(nf.layers[1:]))
    g = nf.gradient()
    ev = Evaluator(obligation(g[0] - g[1], (X1, X2), box_of((X1, X2), -3, 3), None, (), {"V_S1": nf}))
    assert ev.prog.nodes[ev.prog.outputs[0]].op == "mlp_dir"
    c = torch.tensor(rng.uniform(-2.5, 2.5, size=(300, 2)))
    lo, hi = c - 0.02, c + 0.03
    goal, _, _ = ev.enclose(lo, hi, refine_all=True)
    assert bool(((goal[0] <= 0) & (goal[1] >= 0)).all()) and float((goal[1] - goal[0]).max()) < 1e-9
    layers, st, t, Xt, Xg, h = _forms(ev, lo, hi)
    partials = affine.a_range(affine.a_partials_dot(st, t, Xt, Xg, h), h)
    assert float((partials[1] - partials[0]).median()) > 1e-4


@pytest.mark.parametrize("hidden,seed", [((30, 30), 4), ((10, 10, 10), 5)])
def test_directional_enclosure_is_sound_and_never_looser_than_either_form(hidden, seed):
    rng = np.random.default_rng(seed)
    nf = random_mlp("V_S1", (X1, X2), hidden, rng, scale=2.5)
    ev = Evaluator(obligation(_lie(nf), (X1, X2), box_of((X1, X2), -3, 3), None, (), {"V_S1": nf}))
    c = torch.tensor(rng.uniform(-2.5, 2.5, size=(400, 2)))
    lo, hi = c - torch.tensor([0.01, 0.02]), c + torch.tensor([0.01, 0.02])
    goal, _, _ = ev.enclose(lo, hi, refine_all=True)
    pts = lo[None] + torch.rand(8, *lo.shape, dtype=torch.float64) * (hi - lo)[None]
    _, gr = mlp_value_grad(nf, pts.reshape(-1, 2))
    p = pts.reshape(-1, 2)
    lv = (gr[:, 0] * (-p[:, 1]) + gr[:, 1] * (p[:, 0] - 1.25 * (1 - p[:, 0] ** 2) * p[:, 1])).reshape(8, -1)
    assert bool(((lv >= goal[0] - 1e-12) & (lv <= goal[1] + 1e-12)).all())
    layers, st, t, Xt, Xg, h = _forms(ev, lo, hi)
    for form in (affine.a_push_forward(layers, st, t, h), affine.a_partials_dot(st, t, Xt, Xg, h)):
        r = affine.a_range(form, h)
        assert bool((goal[1] - goal[0] <= r[1] - r[0] + 1e-15).all())


def test_arb_encloses_the_directional_derivative():
    rng = np.random.default_rng(6)
    nf = random_mlp("V_S1", (X1, X2), (6, 6, 6), rng, scale=2.0)
    lie = _lie(nf)
    for _ in range(20):
        c = rng.uniform(-2, 2, size=2)
        lo, hi = c - 0.01, c + 0.02
        ev = BoxEvaluator((X1, X2), lo.tolist(), hi.tolist(), {"V_S1": nf})
        X, _ = ev.eval(lie)
        pts = torch.tensor(lo + rng.uniform(size=(50, 2)) * (hi - lo))
        _, gr = mlp_value_grad(nf, pts)
        lv = gr[:, 0] * (-pts[:, 1]) + gr[:, 1] * (pts[:, 0] - 1.25 * (1 - pts[:, 0] ** 2) * pts[:, 1])
        lower, upper = float(X.lower()), float(X.upper())
        assert all(lower - 1e-12 <= float(v) <= upper + 1e-12 for v in lv)
