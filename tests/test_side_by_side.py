"""Measures and estimates computed side by side in threads, and counts remembered by level, give
exactly the numbers of a sequential run (they only change when the work is done)."""
from __future__ import annotations

import os
import sys
from fractions import Fraction

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from cvnl_lang.compiler.passes.candidates import neural_candidate  # noqa: E402
from cvnl_lang.compiler.passes.derive import derive  # noqa: E402
from cvnl_lang.report import area, measure  # noqa: E402
from cvnl_lang.semantics import load_model  # noqa: E402
from cvnl_lang.verify.answers.ledger import Ledger  # noqa: E402
from cvnl_lang.verify.run.candidates import build_candidates  # noqa: E402
from cvnl_lang.verify.run.engine import Context  # noqa: E402
from cvnl_lang.verify.steps import estimate  # noqa: E402
from cvnl_lang.verify.verifiers.numeric import NumericVerifier  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _toy_net(der, shift: float, seed: int = 5):
    rng = np.random.default_rng(seed)
    layers = [(rng.normal(size=(8, 2)), rng.normal(size=8) + shift), (rng.normal(size=(1, 8)), rng.normal(size=1))]
    return neural_candidate(der, "A", layers)


def test_a_count_asked_again_reads_no_grid_even_when_the_grids_do_not_fit(monkeypatch):
    """A 100-subsystem neural run measured each set up to four times (the search's choice, the
    region, the report) through a grid cache too small for its 76 nets, recomputing every grid
    each time; a count already made is now remembered by content and level."""
    from ir_fixtures import toy2
    ir = toy2()
    der = derive(ir)
    sub = ir.subsystem("A")
    computed = []
    real = area._compute
    monkeypatch.setattr(area, "_compute", lambda cand, sub, layout: computed.append(layout) or real(cand, sub, layout))
    monkeypatch.setattr(area, "CACHE_BYTES", 1)          # no grid survives the next one
    monkeypatch.setattr(area, "_counts", type(area._counts)())
    monkeypatch.setattr(area, "_cache", type(area._cache)())
    nets = [_toy_net(der, k / 3) for k in range(3)]
    levels = [0.1, 0.4]
    first = [[area.sublevel_area(c, sub, lv, (151, 151)) for lv in levels] for c in nets]
    assert len(computed) == 3 and len(area._cache) == 1  # the cache keeps only the last grid
    again = [[area.sublevel_area(c, sub, lv, (151, 151)) for lv in levels] for c in nets]
    assert again == first and len(computed) == 3        # remembered: no grid recomputed (was 2 more)
    # a remembered count is the grid's own count; a new level, or other weights, are counted anew
    grid = real(nets[0], sub, (151, 151))
    assert area.count_below(nets[0], sub, (151, 151), 0.4) == (grid.count_below(0.4), grid.V.shape[0])
    area.sublevel_area(nets[0], sub, 0.25, (151, 151))
    assert len(computed) == 4
    area.sublevel_area(_toy_net(der, 0.0, seed=6), sub, 0.4, (151, 151))
    assert len(computed) == 5


def _power3_context():
    ir = load_model(os.path.join(ROOT, "examples", "power3", "power3.net"))
    der = derive(ir)
    eps = Fraction(1, 10 ** 4)
    return Context(ir, der, build_candidates(ir, der), Ledger(NumericVerifier(1000)), eps=eps, margin=eps)


def test_measures_in_threads_equal_measures_in_order(monkeypatch):
    """power3 (three swing machines): the same measures with one thread and with four."""
    ctx = _power3_context()
    names = [s.name for s in ctx.ir.subsystems]
    level_sets = [{n: Fraction(k, 7) * (i + 1) for i, n in enumerate(names)} for k in (1, 2, 5)]

    def measured(threads):
        monkeypatch.setattr(measure, "MEASURE_THREADS", threads)
        monkeypatch.setattr(area, "_counts", type(area._counts)())
        tables = [measure.measure_table(ctx, "quadratic", lv) for lv in level_sets]
        book = measure.MeasureBook(ctx)
        for lv in level_sets:
            book.ask("quadratic", lv)
        book.measure()
        return tables, [book.table("quadratic", lv) for lv in level_sets]

    one, four = measured(1), measured(4)
    assert one == four
    assert one[0] == one[1]                                  # the book measures what the tables do
    assert len({m.value for t in one[0] for m in t.values()}) > 3   # the levels give different sets


def test_chain_estimates_in_threads_equal_estimates_in_order(monkeypatch):
    """The estimator's per-subsystem grids side by side give the sequential chains, step for step
    (pendulum4: four coupled pendulums, so every step reads its sources' boxes)."""
    ir = load_model(os.path.join(ROOT, "examples", "pendulum", "pendulum4.net"))
    der = derive(ir)
    eps = Fraction(1, 10 ** 4)
    ctx = Context(ir, der, build_candidates(ir, der), Ledger(NumericVerifier(1000)), eps=eps, margin=eps)
    names = [s.name for s in ctx.ir.subsystems]

    def chains(threads):
        monkeypatch.setattr(estimate, "ESTIMATE_THREADS", threads)
        est = estimate.ChainEstimator(ctx, "quadratic", side=81)
        out = []
        for scale in (Fraction(1, 10 ** 4), Fraction(1, 100), Fraction(1, 10), Fraction(4)):
            levels = {n: scale for n in names}
            target = {n: scale / 50 for n in names}
            out.append(est.chain(levels, target))
            out.append(est.chain(levels, target, robust=0.02))
            out.append(est.step(levels, target))
        return out

    sequential, threaded = chains(1), chains(2)
    assert sequential == threaded
    closed = [ok for ok, _seq in sequential[0::3]]
    assert any(closed) and not all(closed)                       # chains that close and chains that do not
    assert any(len(seq) > 2 for _ok, seq in sequential[0::3])         # several steps, several source boxes
