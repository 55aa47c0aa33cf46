"""Unit checks of the pipeline's pure parts: Λ and p in exact arithmetic, numeric MLP gradients,
rational square roots, separable sums."""
from fractions import Fraction
from pathlib import Path

import numpy as np
import sympy as sp

from cvnl_lang.compiler.rational import sqrt_upper
from cvnl_lang.grid import mlp_value_grad
from cvnl_lang.verify.steps.mmatrix import SubsystemBounds, build_lambda, check_decrease, find_p, is_certified

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_find_p_returns_an_exactly_checked_decreasing_vector():
    lam = [[Fraction(-1), Fraction(1, 2)], [Fraction(1, 3), Fraction(-1)]]
    c = [Fraction(1), Fraction(2)]
    p = find_p(lam, c)
    assert p is not None and is_certified(lam, p, c)
    assert all(v < 0 for v in check_decrease(lam, p))


def test_find_p_refuses_when_minus_lambda_is_not_an_m_matrix():
    assert find_p([[Fraction(-1), Fraction(2)], [Fraction(2), Fraction(-1)]], [Fraction(1), Fraction(1)]) is None


def test_lambda_follows_gain1_and_gain2():
    b = SubsystemBounds(lam_min_Q=Fraction(1), lam_min_P=Fraction(1, 2), lam_max_P=Fraction(2))
    lam = build_lambda(["A", "B"], {"A": b, "B": b}, {"A": Fraction(1, 10), "B": Fraction(0)},
                       {("A", "B"): Fraction(1, 20)})
    assert lam[0][0] == Fraction(-1, 2) + 2 * (Fraction(1, 10) + Fraction(1, 20)) / Fraction(1, 2)
    assert lam[0][1] == Fraction(1, 20) / Fraction(1, 2)
    assert lam[1][0] == 0 and lam[1][1] == Fraction(-1, 2)


def test_sqrt_upper_is_an_upper_bound():
    for x in (Fraction(2), Fraction(1, 3), Fraction(10 ** 12 + 1, 7), Fraction(0)):
        r = sqrt_upper(x)
        assert r * r >= x and float(r) - float(x) ** 0.5 < 1e-9 * max(1.0, float(x) ** 0.5)


def test_split_separable():
    from fractions import Fraction

    from cvnl_lang.compiler.obligation import Constraint, Obligation
    from cvnl_lang.compiler.passes.relax import split_separable
    a, b, c, d = sp.symbols("a b c d", real=True)
    box = {s: (Fraction(-1), Fraction(1)) for s in (a, b, c, d)}
    region = (Constraint(a ** 2 + b ** 2, None, Fraction(1)), Constraint(c ** 2 + d ** 2, None, Fraction(1)))
    ob = Obligation("g", "local_gain", (a, b, c, d), box, region, sp.expand(3 * a ** 2 + a * b + 2 * c * d + 1), None)
    groups = [("target", (a, b)), ("source", (c, d))]
    parts = split_separable(ob, groups)
    assert [p.id for p in parts] == ["g.target", "g.source"]
    assert [p.goal for p in parts] == [3 * a ** 2 + a * b + 1, 2 * c * d]
    assert [p.variables for p in parts] == [(a, b), (c, d)]
    assert [len(p.region) for p in parts] == [1, 1]
    assert split_separable(ob.__class__(**{**ob.__dict__, "goal": a * c}), groups) is None
    # a constraint that reads both groups is not a product set: no split
    joint = ob.__class__(**{**ob.__dict__, "region": (Constraint(a + c, None, Fraction(1)),)})
    assert split_separable(joint, groups) is None


def test_mlp_gradient_matches_finite_differences():
    rng = np.random.default_rng(3)
    layers = [(rng.normal(size=(7, 2)), rng.normal(size=7)), (rng.normal(size=(5, 7)), rng.normal(size=5)),
              (rng.normal(size=(1, 5)), rng.normal(size=1))]
    X = rng.normal(size=(200, 2))
    v, g = mlp_value_grad(layers, X)
    h = 1e-6
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        fd = (mlp_value_grad(layers, X + e, need_grad=False)[0] - mlp_value_grad(layers, X - e, need_grad=False)[0]) / (2 * h)
        assert np.max(np.abs(fd - g[:, k])) < 1e-6


def test_area_of_a_neural_sublevel_set_uses_values_only():
    """Area grids evaluate V alone (no gradient); a 'V = |x|^2'-like net gives the disc's area."""
    import os
    import sys
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from ir_fixtures import toy2
    from cvnl_lang.compiler.passes.candidates import neural_candidate
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.report.area import sublevel_area
    ir = toy2()
    der = derive(ir)
    # V(x, y) = 0.5 + 0.5 tanh(x - 3) ... a plane-like function: V <= level is a half-plane x <= t
    layers = [(np.array([[1.0, 0.0]]), np.array([0.0])), (np.array([[1.0]]), np.array([0.0]))]
    cand = neural_candidate(der, "A", layers)
    area = sublevel_area(cand, ir.subsystem("A"), np.tanh(0.5), shape=(401, 401))
    assert abs(area - (0.5 + 2) * 4) < 0.1   # {x <= 0.5} within [-2, 2]^2


def test_estimator_grid_cache_stays_within_its_byte_budget(monkeypatch):
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.semantics import load_model
    from cvnl_lang.verify.steps import estimate
    from cvnl_lang.verify.run.engine import Context
    from cvnl_lang.verify.answers.ledger import Ledger
    from cvnl_lang.verify.verifiers.numeric import NumericVerifier
    from cvnl_lang.verify.run.candidates import build_candidates
    ir = load_model(str(EXAMPLES / "toy/toy2.net"))
    der = derive(ir)
    ctx = Context(ir, der, build_candidates(ir, der), Ledger(NumericVerifier(1000)), eps=Fraction(1, 10 ** 4),
                  margin=Fraction(1, 10 ** 4))
    est = estimate.ChainEstimator(ctx, "quadratic", side=41)
    name = ir.subsystems[0].name
    full = est.models[name].full
    one = estimate._nbytes(est._eval(name, full))
    monkeypatch.setattr(estimate, "CACHE_BYTES", 5 * one)
    for k in range(40):  # 40 distinct grids through a cache that holds five
        est._eval(name, full * (1 - k / 100))
        assert est._bytes <= 5 * one
    assert 1 <= len(est._cache) <= 5
    # the most recent grid is still there; a reused one moves to the back
    assert est._eval(name, full * (1 - 39 / 100)) is est._cache[next(reversed(est._cache))]


def test_area_grids_are_cached_by_content_within_a_byte_budget(monkeypatch):
    """Equal candidates share a grid, different weights never do (a cache keyed by object identity
    gave a freed candidate's grid to the next one with the same id), and the cache is bounded."""
    import os
    import sys
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from ir_fixtures import toy2
    from cvnl_lang.compiler.passes.candidates import neural_candidate
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.report import area
    ir = toy2()
    der = derive(ir)
    sub = ir.subsystem("A")

    def net(shift):
        return neural_candidate(der, "A", [(np.array([[1.0, 0.0]]), np.array([shift])),
                                           (np.array([[1.0]]), np.array([0.0]))])
    a, a_again, b = net(0.0), net(0.0), net(1.0)
    assert area._content_key(a, sub, (101, 101)) == area._content_key(a_again, sub, (101, 101))
    assert area._content_key(a, sub, (101, 101)) != area._content_key(b, sub, (101, 101))
    level = float(np.tanh(0.5))
    assert abs(area.sublevel_area(a, sub, level, (401, 401)) - 10.0) < 0.1   # {x <= 0.5}
    assert abs(area.sublevel_area(b, sub, level, (401, 401)) - 6.0) < 0.1    # {x <= -0.5}
    monkeypatch.setattr(area, "CACHE_BYTES", 3 * 101 * 101 * 8)
    for k in range(10):
        area.sublevel_area(net(k / 10), sub, level, (101, 101))
        assert area._cached_bytes <= area.CACHE_BYTES or len(area._cache) == 1


def test_area_counts_of_float32_grids_equal_a_float64_evaluation():
    """Area grids run networks in float32 and re-evaluate, in float64, the points within the band
    of a level; the counts must equal counting a float64 evaluation, at levels placed exactly on
    grid values (the hardest case for a float32 comparison) and between them."""
    import os
    import sys
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from ir_fixtures import toy2
    from cvnl_lang.compiler.obligation import Obligation
    from cvnl_lang.compiler.passes.candidates import neural_candidate
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.report import area
    from cvnl_lang.grid import CompiledObligation
    ir = toy2()
    der = derive(ir)
    sub = ir.subsystem("A")
    rng = np.random.default_rng(3)
    layers = [(rng.normal(size=(16, 2)) * 2, rng.normal(size=16)), (rng.normal(size=(16, 16)), rng.normal(size=16)),
              (rng.normal(size=(1, 16)), rng.normal(size=1))]
    cand = neural_candidate(der, "A", layers)
    grid = area.grid_values(cand, sub, (301, 301))
    assert grid.V.dtype == np.float32 and grid.band > 0
    mesh = np.meshgrid(*grid.axes, indexing="ij")
    X = np.stack([m.ravel() for m in mesh], axis=1)
    V64 = CompiledObligation(Obligation("a", "box", tuple(cand.symbols), {}, (), cand.V, None,
                                        functions=cand.functions)).evaluate(X)[0]
    # levels a hair off grid values: float64 itself is not reproducible to the last bit across
    # batch sizes (matmul blocking), so a level exactly on a value could go either way
    on_values = V64[rng.integers(0, V64.size, 20)]
    quantiles = np.quantile(V64, [0.01, 0.2, 0.5, 0.77, 0.99])
    levels = list(quantiles + 1e-9 * np.abs(quantiles)) + list(on_values + 1e-9 * np.abs(on_values))
    levels += list(on_values - 1e-9 * np.abs(on_values))
    near = [np.count_nonzero(np.abs(grid.V - np.float32(lv)) <= grid.band) for lv in levels]
    assert sum(near) >= 40   # the re-evaluated band is exercised
    for level in levels:
        assert grid.count_below(float(level)) == int(np.count_nonzero(V64 <= level))


def test_area_prefetch_and_foreground_compute_each_grid_once(monkeypatch):
    """The background prefetch and a foreground request for the same grid share one computation."""
    import os
    import sys
    import threading
    import time
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from ir_fixtures import toy2
    from cvnl_lang.compiler.passes.candidates import neural_candidate
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.report import area
    ir = toy2()
    der = derive(ir)
    sub = ir.subsystem("A")
    cand = neural_candidate(der, "A", [(np.array([[1.0, 0.0]]), np.array([0.123])),
                                       (np.array([[1.0]]), np.array([0.0]))])
    calls = []
    real = area._compute_grid

    def slow(*a):
        calls.append(threading.current_thread().name)
        time.sleep(0.3)
        return real(*a)
    monkeypatch.setattr(area, "_compute_grid", slow)
    t = area.prefetch([(cand, sub)], shape=(201, 201))
    time.sleep(0.05)
    grid = area.grid_values(cand, sub, (201, 201))   # waits for the prefetch thread's result
    t.join()
    assert calls == ["area-prefetch"]
    assert area.grid_values(cand, sub, (201, 201)) is grid
