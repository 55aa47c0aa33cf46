"""The obligation builders and their named transformations (compiler/passes/queries.py, relax.py).

Each transformation must return a statement whose answer implies the original's: a relaxed sup is
never below the original sup (checked by sampling), a split sup adds up to the joint one, a band
statement is the violation query read the other way. Run on toy2 (a 2-D oscillator and a 1-D cubic
decay, both couplings affine in their source) and on hand-made obligations with a non-affine source.
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.compiler.obligation import Constraint, Obligation
from cvnl_lang.compiler.passes import obligations as O
from cvnl_lang.compiler.passes import queries as Q
from cvnl_lang.compiler.passes.candidates import quadratic_candidate
from cvnl_lang.compiler.passes.derive import derive
from cvnl_lang.compiler.passes.relax import (band_statement, restrict_box, sources_to_boxes, split_separable,
                                             sup_over_box)
from ir_fixtures import toy2


@pytest.fixture(scope="module")
def toy():
    ir = toy2()
    der = derive(ir)
    cands = {n: quadratic_candidate(der, n) for n in ("A", "B")}
    return ir, der, cands


def _f(e, subs):
    return float(e.subs(subs))


def test_the_reach_query_states_the_papers_inequality(toy):
    """The decided reach query, before relaxation, has exactly the ineq3 expression of the paper
    form (one builder for both)."""
    ir, der, c = toy
    v = {"A": Fraction(1), "B": Fraction(1, 5)}
    eps = Fraction(1, 10000)
    query = Q.reach_violation(ir, der, c["A"], c, v["A"], v, eps)
    paper = O.reach_direct(ir, der, c["A"], {"B": c["B"]}, Fraction(1, 2), v["A"], {"B": v["B"]}, eps)
    assert query.region[1].expr == paper.goal
    assert query.region[1].lo == -eps and query.goal == c["A"].V and query.is_query
    assert [x.name for x in query.variables] == [x.name for x in paper.variables]


def test_relaxing_sources_to_boxes_only_enlarges(toy):
    ir, der, c = toy
    v = {"A": Fraction(1), "B": Fraction(1, 5)}
    eps = Fraction(1, 10000)
    boxes = {n: Q.sublevel_box(ir, der, n, v[n]) for n in v}
    original = Q.reach_violation(ir, der, c["A"], c, v["A"], v, eps)
    relaxed = Q.reach_violation_in_boxes(ir, der, c["A"], c, v, eps, boxes, "quadratic")
    zb = next(iter(c["B"].symbols))
    x, y = c["A"].symbols
    assert relaxed.variables == (x, y), "an affine coupling leaves one subsystem's dimension"
    assert len(relaxed.region) == 2 and relaxed.box[x] == boxes["A"][x]
    lo, hi = (float(b) for b in boxes["B"][zb])
    rng = np.random.default_rng(0)
    for _ in range(60):
        px, py = rng.uniform(-1, 1, 2)
        zs = np.linspace(lo, hi, 41)  # the source's box, which encloses its set
        worst = max(_f(original.region[1].expr, {x: px, y: py, zb: z}) for z in zs)
        assert _f(relaxed.region[1].expr, {x: px, y: py}) >= worst - 1e-12


def test_a_non_affine_source_stays_a_search_variable():
    x, z = sp.symbols("T.x S.z", real=True)
    box = {x: (Fraction(-1), Fraction(1)), z: (Fraction(-2), Fraction(2))}
    ob = Obligation("q", "reach_direct", (x, z), box,
                    (Constraint(x ** 2, None, Fraction(1)), Constraint(-x ** 2 + x * sp.sin(z) + 3 * z, Fraction(0), None),
                     Constraint(z ** 2, None, Fraction(1))), x ** 2, None)
    relaxed = sources_to_boxes(ob, {"S": {z: (Fraction(-1), Fraction(1))}})
    assert relaxed.variables == (x, z) and relaxed.box[z] == (Fraction(-1), Fraction(1))
    assert len(relaxed.region) == 2  # the source's own set is replaced by its box
    expr, left = sup_over_box(3 * z + x * z, {z: (Fraction(-1), Fraction(1))})
    assert left == []
    for px in (-4.0, -3.0, 0.5):  # sup over z in [-1, 1] of (3 + x) z is |3 + x|
        assert _f(expr, {x: px}) == pytest.approx(abs(3 + px))


def test_relaxation_refuses_an_upper_bounded_mixed_constraint():
    x, z = sp.symbols("T.x S.z", real=True)
    box = {x: (Fraction(-1), Fraction(1)), z: (Fraction(-1), Fraction(1))}
    ob = Obligation("q", "gain", (x, z), box, (Constraint(x + z, None, Fraction(1)),), x, None)
    with pytest.raises(ValueError):
        sources_to_boxes(ob, {"S": {z: (Fraction(-1), Fraction(1))}})


def test_gain_queries_are_relaxed_and_narrowed(toy):
    ir, der, c = toy
    v = {"A": Fraction(1), "B": Fraction(1, 5)}
    boxes = {n: Q.sublevel_box(ir, der, n, v[n]) for n in v}
    g = Q.gain_in_boxes(ir, der, c["A"], c["B"], v["A"], v["B"], boxes)
    assert g.id == "gain.A.B" and g.variables == tuple(c["A"].symbols) and g.is_query
    x, y = c["A"].symbols
    assert g.box[x] == boxes["A"][x] and g.box[y] == boxes["A"][y]


def test_split_step1_sups_add_up(toy):
    ir, der, c = toy
    lv = {"A": Fraction(1, 2), "B": Fraction(1, 10)}
    pieces = [q for slot, q in Q.pair_sups(ir, der, "paper", lv) if slot == ("B", "A")]
    joint = O.local_gain(ir, der, "B", "A", lv["B"], lv["A"])
    assert {q.id for q in pieces} <= {"local_gain.B.A.target", "local_gain.B.A.source"} and pieces
    assert sp.expand(sum(q.goal for q in pieces) - joint.goal) == 0
    for q in pieces:  # each piece reads one subsystem only, in that subsystem's sublevel box
        assert {s.name.split(".")[0] for s in q.variables} in ({"A"}, {"B"})


def test_band_statement_reads_the_violation_query_the_other_way(toy):
    ir, der, c = toy
    v = {"A": Fraction(1), "B": Fraction(1, 5)}
    eps = Fraction(1, 10000)
    boxes = {n: Q.sublevel_box(ir, der, n, v[n]) for n in v}
    q = Q.reach_violation_in_boxes(ir, der, c["A"], c, v, eps, boxes, "quadratic")
    band = band_statement(q, Fraction(1, 3), eps, "reach_band.A", {"inner": Fraction(1, 3)})
    assert band.bound == -eps and band.goal == q.region[1].expr
    assert band.region == (Constraint(c["A"].V, Fraction(1, 3), v["A"]),)
    assert band.box == q.box and band.variables == q.variables


def test_restrict_box_changes_only_named_variables():
    x, y = sp.symbols("a.x a.y", real=True)
    ob = Obligation("q", "local", (x, y), {x: (Fraction(-2), Fraction(2)), y: (Fraction(-2), Fraction(2))},
                    (), x + y, None)
    r = restrict_box(ob, {x: (Fraction(-1), Fraction(1))})
    assert r.box == {x: (Fraction(-1), Fraction(1)), y: (Fraction(-2), Fraction(2))}
    assert ob.box[x] == (Fraction(-2), Fraction(2))  # a new obligation; the original is unchanged


def test_split_is_refused_when_the_region_is_not_a_product():
    x, y = sp.symbols("a.x b.y", real=True)
    box = {x: (Fraction(-1), Fraction(1)), y: (Fraction(-1), Fraction(1))}
    ob = Obligation("q", "local_gain", (x, y), box, (Constraint(x + y, None, Fraction(1)),), x ** 2 + y ** 2, None)
    assert split_separable(ob, [("target", (x,)), ("source", (y,))]) is None
