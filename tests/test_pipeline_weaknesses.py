"""Each weakness of the authors' implementation listed in the reference table (table1.md), avoided."""
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.compiler.obligation import Constraint
from cvnl_lang.compiler.passes.candidates import neural_candidate
from cvnl_lang.compiler.passes.derive import derive
from cvnl_lang.semantics import load_model
from cvnl_lang.verify.steps import chain as chain_mod
from cvnl_lang.verify.run import engine
from cvnl_lang.verify.answers.ledger import Ledger
from cvnl_lang.compiler.passes.relax import sup_over_box as relax_sources
from cvnl_lang.verify.run.candidates import build_candidates
from cvnl_lang.verify.verifiers.builtin import BuiltinVerifier

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def toy():
    ir = load_model(str(EXAMPLES / "toy/toy2.net"))
    der = derive(ir)
    cands = build_candidates(ir, der)
    ctx = engine.Context(ir, der, cands, Ledger(BuiltinVerifier(30)), eps=Fraction(1, 10 ** 4),
                         margin=Fraction(1, 10 ** 4))
    iso = engine.step0(ctx, ["quadratic"])
    local = engine.step1(ctx, iso["quadratic"])
    assert local.ok
    return ctx, iso, local


def test_reach_iteration_is_jacobi_not_gauss_seidel(toy, monkeypatch):
    """Every source set used in iteration m is the previous iterate's, never a level updated in place."""
    ctx, iso, local = toy
    calls = []
    real = chain_mod.source_boxes

    def spy(ctx_, kind, levels):
        calls.append(dict(levels))
        return real(ctx_, kind, levels)

    monkeypatch.setattr(chain_mod, "source_boxes", spy)
    start = {n: lv.outer for n, lv in iso["quadratic"].items()}
    res = chain_mod.chain(ctx, "quadratic", start, local.levels)
    assert res.ok and len(res.levels) >= 2
    names = list(start)
    for m in range(len(res.levels) - 1):
        used = calls[m]
        assert sorted(used.items()) == sorted((n, res.levels[m][n]) for n in names)


def test_no_silent_nonnegativity_hypothesis_on_V(toy):
    ctx, _iso, _local = toy
    Vs = {c.V for per in ctx.candidates.values() for c in per.values()}
    for e in ctx.ledger.entries:
        for con in e.obligation.region:
            assert not (con.expr in Vs and con.lo == 0), f"{e.id} adds 0 <= V"


def test_level_below_min_V_is_not_a_certificate(toy):
    """A neural candidate whose V(0) exceeds its inner level gives an empty set: not certified."""
    ctx, iso, _local = toy
    rng = np.random.default_rng(0)
    layers = [(rng.normal(size=(4, 2)) * 0.1, np.zeros(4)), (rng.normal(size=(1, 4)) * 0.1, np.array([5.0]))]
    cand = neural_candidate(ctx.der, "A", layers)
    ctx.candidates.setdefault("neural", {})["A"] = cand
    try:
        lv = engine.learned_isolated(ctx, "A", "neural", iso["quadratic"]["A"])
    finally:
        del ctx.candidates["neural"]
    assert not lv.ok


def test_an_estimate_never_stands_in_for_a_certified_answer(toy, monkeypatch):
    """Even if the search's estimates claim success everywhere (a non-monotone or wrong guess), a level
    is reported only when the sound verifier certified the chain."""
    ctx, iso, local = toy
    from cvnl_lang.verify.steps import estimate

    monkeypatch.setattr(estimate.ChainEstimator, "chain", lambda self, start, target, **kw: (True, [start]))
    monkeypatch.setattr(estimate.ChainEstimator, "step", lambda self, v, target, bbox=None: {n: 0.0 for n in v})

    from cvnl_lang.verify.contract import ProofResult, SerialVerifier, Status, SupResult

    class Refusing(SerialVerifier):
        name = "refusing"

        def __init__(self, inner):
            self.inner = inner

        def sup(self, ob, tol):
            if ob.kind == "reach_direct":
                return SupResult(upper=float("inf"))   # refused for the test: no bound
            return self.inner.sup(ob, tol)

        def prove(self, ob, max_boxes=None):
            if ob.kind == "reach_direct":
                return ProofResult(Status.UNKNOWN, reason="refused for the test")
            return self.inner.prove(ob, max_boxes)

    strict = engine.Context(ctx.ir, ctx.der, ctx.candidates, Ledger(Refusing(ctx.ledger.verifier)), ctx.eps,
                            ctx.margin)
    outer = {n: lv.outer for n, lv in iso["quadratic"].items()}
    uni, _best = engine.reach_step(strict, "quadratic", outer, local.levels, "uniform", "reach(quadratic)")
    assert not uni.ok


def test_certified_sets_stay_inside_the_box_at_network_level(toy):
    """Final levels never exceed the isolated ones, whose sets are kept off the box boundary."""
    ctx, iso, local = toy
    outer = {n: lv.outer for n, lv in iso["quadratic"].items()}
    uni, _ = engine.reach_step(ctx, "quadratic", outer, local.levels, "uniform", "reach(quadratic)")
    assert uni.ok
    for sub in ctx.ir.subsystems:
        n = sub.name
        level = uni.levels[n]
        assert level <= iso["quadratic"][n].outer
        cand = ctx.candidates["quadratic"][n]
        f = sp.lambdify(cand.symbols, cand.V)
        rng = np.random.default_rng(2)
        for k, st in enumerate(sub.states):  # sample every face of the box
            for side in (float(st.lo), float(st.hi)):
                pts = [rng.uniform(float(s.lo), float(s.hi), 500) for s in sub.states]
                pts[k] = np.full(500, side)
                assert np.all(np.asarray(f(*pts)) > float(level))


def test_coupling_form_is_not_hard_coded():
    """Couplings are whatever the model says: affine ones get a closed-form sup over the source box,
    others keep the source states as search variables."""
    ti, tj, si = sp.symbols("ti tj si", real=True)
    box = {tj: (Fraction(-1), Fraction(1))}
    relaxed, left = relax_sources(3 * si * tj, box)
    assert left == [] and sp.simplify(relaxed - 3 * sp.Abs(si)) == 0
    relaxed, left = relax_sources(sp.sin(tj - ti), box)
    assert left == [tj] and relaxed == sp.sin(tj - ti)
