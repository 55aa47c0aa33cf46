"""Obligation builders: ids, kinds, regions (box-bounded, no silent 0 <= V), bounds, query forms, spans."""
from __future__ import annotations

from dataclasses import replace
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.compiler.ir import CouplingIR
from cvnl_lang.compiler.obligation import KINDS
from cvnl_lang.compiler.passes import obligations as O
from cvnl_lang.compiler.passes.candidates import neural_candidate, polynomial_candidate, quadratic_candidate
from cvnl_lang.compiler.passes.derive import derive
from cvnl_lang.diagnostics import Span
from ir_fixtures import toy2, vdp10


@pytest.fixture(scope="module")
def vdp():
    ir = vdp10(3)
    return ir, derive(ir)


def small_net(der, name, seed=0, bias_out=0.3):
    rng = np.random.default_rng(seed)
    n = len(der.subsystems[name].symbols)
    return neural_candidate(der, name, [(rng.normal(size=(3, n)) * 0.5, rng.normal(size=3) * 0.1),
                                        (rng.normal(size=(1, 3)), np.array([bias_out]))])


def _no_silent_nonneg(ob):
    for c in ob.region:
        assert not (c.lo == 0 and c.hi is None), f"{ob.id}: a silent 0 <= V constraint"


def test_local_forms(vdp):
    ir, der = vdp
    ob = O.local(ir, der, "S1", 0.2243, r="0.5")
    assert ob.id == "local.S1" and ob.kind == "local" and ob.bound == Fraction(1, 4)
    assert ob.region[0].hi == Fraction("0.2243") and ob.region[0].lo is None
    assert set(ob.box) == set(ob.variables) and ob.box[ob.variables[1]] == (Fraction("-5.5"), Fraction("5.5"))
    q = O.local(ir, der, "S1", 0.2243)
    assert q.is_query and q.with_bound(Fraction(1, 4)).bound == Fraction(1, 4)
    iso = O.local_isolated(ir, der, "S1", 0.2243, "1e-4")
    assert iso.bound == ((1 - Fraction(1, 10000)) / 2) ** 2 and iso.meta["form"] == "isolated"
    x1, x2 = iso.variables
    # ||P Dg||_F^2 for the reversed Van der Pol: P Dg has one non-zero column pair
    mu = sp.Rational("1.25")
    P = der.subsystems["S1"].P
    Dg = sp.Matrix([[0, 0], [2 * mu * x1 * x2, mu * x1 ** 2]])
    assert sp.expand(iso.goal - sum(v ** 2 for v in P * Dg)) == 0
    with pytest.raises(ValueError):
        O.local_isolated(ir, der, "S1", 0.2243, 1)


def test_local_gain_count_ids_and_variables(vdp):
    ir, der = vdp
    obs = [O.local_gain(ir, der, t, s, "0.02", "0.03", r="0.1") for (t, s) in sorted(der.couplings)]
    assert len(obs) == 19 and len({o.id for o in obs}) == 19
    ob = next(o for o in obs if o.id == "local_gain.S1.S9")
    assert [str(v) for v in ob.variables] == ["S1.x1", "S1.x2", "S9.x1", "S9.x2"]
    assert ob.bound == Fraction(1, 100) and len(ob.region) == 2
    _no_silent_nonneg(ob)


def test_roa_band_and_box_faces(vdp):
    ir, der = vdp
    q = quadratic_candidate(der, "S2")
    ob = O.roa(ir, der, q, "0.0994", "1.3662", "1e-4")
    assert ob.id == "quad_roa.S2" and ob.kind == "quad_roa" and ob.bound == -Fraction(1, 10000)
    assert ob.region[0].lo == Fraction("0.0994") and ob.region[0].hi == Fraction("1.3662")
    x = sp.Matrix(ob.variables)
    f = der.subsystems["S2"].f
    assert sp.expand(ob.goal - (2 * x.T * der.subsystems["S2"].P * f)[0]) == 0
    faces = O.box(ir, der, q, "1.3662")
    assert [b.id for b in faces] == ["box.S2.quad.x1.lo", "box.S2.quad.x1.hi", "box.S2.quad.x2.lo",
                                     "box.S2.quad.x2.hi"]
    b = faces[0]
    assert b.box[b.variables[0]] == (Fraction("-2.5"), Fraction("-2.5"))
    assert b.goal == -q.V and b.bound == -(Fraction("1.3662") + Fraction(1, 10000))
    assert O.roa(ir, der, q, 0.1, 1, None).is_query


def test_neural_candidate_and_kinds(vdp):
    ir, der = vdp
    n = small_net(der, "S3")
    ob = O.roa(ir, der, n, "0.1", "0.5", "1e-4")
    assert ob.kind == "neural_roa" and "V_S3" in ob.functions and "tanh" in ob.needs
    assert any(isinstance(a, sp.Derivative) for a in ob.goal.atoms(sp.Derivative))
    incl = O.neural_incl(ir, der, n, "0.2", "1.5")
    assert incl.id == "neural_incl.S3" and incl.goal == der.subsystems["S3"].V and incl.bound == Fraction("1.5")
    with pytest.raises(ValueError):
        neural_candidate(der, "S3", [(np.ones((3, 3)), np.zeros(3)), (np.ones((1, 3)), np.zeros(1))])
    p = polynomial_candidate(der, "S3", [("1.5", [2, 0]), ("1", [0, 2])])
    assert O.roa(ir, der, p, "0.1", "1", "1e-4").kind == "poly_roa"


def test_nonempty_witness_above_min_V(vdp):
    ir, der = vdp
    n = small_net(der, "S1", bias_out=0.3)
    from cvnl_lang.compiler.passes.candidates import mlp_forward
    nf = n.functions["V_S1"]
    assert abs(mlp_forward(nf, np.zeros((1, 2)))[0]) > 1e-3  # V(0) != 0, like the paper's nets
    grid = np.stack(np.meshgrid(np.linspace(-2.5, 2.5, 41), np.linspace(-5.5, 5.5, 41)), -1).reshape(-1, 2)
    vmin = mlp_forward(nf, grid).min()
    ob = O.nonempty(ir, der, n, vmin + 0.01)
    pt = [ob.box[v][0] for v in ob.variables]
    assert all(ob.box[v][0] == ob.box[v][1] for v in ob.variables)
    assert mlp_forward(nf, np.array([[float(p) for p in pt]]))[0] <= vmin + 0.01
    with pytest.raises(ValueError):
        O.nonempty(ir, der, n, vmin - 1.0)
    # the batched search picks what a point-by-point scan of the grid (0 first on each axis) picks
    axes = [[0.0] + [round(float(v), 6) for v in np.linspace(-2.5, 2.5, 41)],
            [0.0] + [round(float(v), 6) for v in np.linspace(-5.5, 5.5, 41)]]
    scan = min(((mlp_forward(nf, np.array([[a, b]]))[0], k) for k, (a, b) in
                enumerate((a, b) for a in axes[0] for b in axes[1])))
    first = [(a, b) for a in axes[0] for b in axes[1]][scan[1]]
    assert [float(p) for p in pt] == list(first)


def test_gain_reach_reach_direct(vdp):
    ir, der = vdp
    q = {n: quadratic_candidate(der, n) for n in der.subsystems}
    g = O.gain(ir, der, q["S1"], q["S9"], "1.5", "1.2", "0.01")
    assert g.id == "gain.S1.S9" and g.bound == Fraction(1, 100) and len(g.variables) == 4
    x = sp.Matrix(q["S1"].symbols)
    G = der.couplings[("S1", "S9")].G
    assert sp.expand(g.goal - (2 * x.T * der.subsystems["S1"].P * G)[0]) == 0
    r = O.reach(ir, der, q["S1"], "0.2", "1.5", "0.03", "1e-4")
    assert r.id == "reach.S1" and r.bound == -Fraction(1, 10000) - Fraction(3, 100)
    assert O.reach(ir, der, q["S1"], "0.2", "1.5", None, "1e-4").is_query
    srcs = [s for (t, s) in der.couplings if t == "S2"]
    rd = O.reach_direct(ir, der, q["S2"], {s: q[s] for s in srcs}, "0.1", "1.3", {s: "1.2" for s in srcs}, "1e-4")
    assert rd.id == "reach_direct.S2" and [str(v)[:2] for v in rd.variables][::2] == ["S2", "S6", "S9"]
    assert len(rd.region) == 3 and rd.bound == -Fraction(1, 10000)
    for ob in (g, r, rd):
        _no_silent_nonneg(ob)
        assert set(ob.box) == set(ob.variables) and ob.kind in KINDS


def test_spans_come_from_the_model():
    ir = toy2()
    span = Span("toy.net", 7, 3, 7, 30)
    cps = tuple(replace(c, span=span) if c.target == "A" else c for c in ir.couplings)
    ir = replace(ir, couplings=cps)
    der = derive(ir)
    ob = O.local_gain(ir, der, "A", "B", "0.1", "0.1")
    assert ob.origin == span and ob.meta["subsystems"] == ["A", "B"]
    assert O.exact(0.2243) == Fraction(2243, 10000) and O.exact("1e-4") == Fraction(1, 10000)
    assert isinstance(ir.couplings[0], CouplingIR)
