"""Expanding-interior SOS against systems whose answer is known in closed form.

Every level the SDP reports is a numerical claim; these tests compare it with the exact answer
and re-check the claim by dense sampling (and, on the 1-D case, exactly with z3)."""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

pytest.importorskip("cvxpy")

from cvnl_lang.grid import CompiledExpressions, mesh_points  # noqa: E402
from cvnl_lang.sos import SOSResult, sos_lyapunov  # noqa: E402

HALF = sp.Rational(1, 2)


def sublevel_area(result: SOSResult, level: float, box, grid) -> float:
    """(fraction of the grid's points with V <= level) x box area, on a grid of grid[k] points
    along axis k."""
    axes = [np.linspace(float(lo), float(hi), k) for (lo, hi), k in zip(box, grid)]
    V = CompiledExpressions(result.variables, [result.V]).evaluate(mesh_points(axes))[0]
    return np.count_nonzero(V <= level) / V.size * float(np.prod([float(hi) - float(lo) for lo, hi in box]))


def lie_and_value(result: SOSResult, f: sp.Matrix):
    """numpy functions V(points) and ∇V·f(points) for the exact rounded V."""
    x = list(result.variables)
    v = result.V
    lie = sum(sp.diff(v, xk) * fk for xk, fk in zip(x, f))
    v_fn = sp.lambdify(x, v, "numpy")
    lie_fn = sp.lambdify(x, lie, "numpy")
    return (lambda pts: np.asarray(v_fn(*pts.T), dtype=float) + 0 * pts[:, 0],
            lambda pts: np.asarray(lie_fn(*pts.T), dtype=float) + 0 * pts[:, 0])


def assert_decreasing_on_sublevel(result, f, box, n_samples=60_000, seed=0, exclude=1e-2):
    rng = np.random.default_rng(seed)
    lo = np.array([b[0] for b in box], dtype=float)
    hi = np.array([b[1] for b in box], dtype=float)
    pts = lo + (hi - lo) * rng.random((n_samples, len(box)))
    v_fn, lie_fn = lie_and_value(result, f)
    inside = pts[(v_fn(pts) <= result.claimed_level) & (np.linalg.norm(pts, axis=1) > exclude)]
    assert len(inside) > 100, "the claimed sublevel set should not be tiny"
    worst = lie_fn(inside).max()
    assert worst < 0, f"grad V . f = {worst} >= 0 inside the claimed sublevel set"
    return inside


def test_one_dimensional_cubic_level_is_the_exact_roa():
    # ẋ = -x + x³: ROA (-1, 1); V = x²/2 (P solves 2·(-1)·P = -1), so the best level is 1/2
    x = sp.Symbol("x", real=True)
    f = sp.Matrix([-x + x**3])
    result = sos_lyapunov(f, [x], sp.Matrix([[HALF]]), degree=2, multiplier_degree=2,
                          iterations=0)
    assert result.claimed_level == pytest.approx(0.5, abs=2e-3)
    assert result.claimed_level <= 0.5 + 1e-6
    assert result.terms == [(Fraction(1, 2), (2,))]
    assert sp.expand(result.V - x**2 / 2) == 0
    assert_decreasing_on_sublevel(result, f, [(-1.5, 1.5)])


def test_one_dimensional_claim_holds_exactly_with_z3():
    z3 = pytest.importorskip("z3")
    x = sp.Symbol("x", real=True)
    result = sos_lyapunov(sp.Matrix([-x + x**3]), [x], sp.Matrix([[HALF]]), degree=4,
                          multiplier_degree=2, iterations=2, progress=True)
    level = Fraction(result.claimed_level)
    xv = z3.Real("x")
    v = sum(z3.RealVal(str(c)) * xv ** m[0] for c, m in result.terms)
    dv = sum(z3.RealVal(str(c)) * m[0] * xv ** (m[0] - 1) for c, m in result.terms)
    solver = z3.Solver()
    solver.set("timeout", 20_000)
    solver.add(v <= z3.RealVal(str(level)), xv != 0, dv * (-xv + xv ** 3) >= 0)
    assert solver.check() == z3.unsat
    # and the certified set is nearly the whole ROA: {x²/2 <= β} ⊂ {V <= level}, β -> 1/2
    assert result.shape_level == pytest.approx(0.5, abs=5e-3)


def test_linear_system_level_is_fixed_by_the_box():
    # ẋ = A x is globally stable, so only the box limits {xᵀPx <= c}:
    # the exact largest level is min_k b_k² / (P⁻¹)_kk
    x1, x2 = sp.symbols("x1 x2", real=True)
    a = sp.Matrix([[-1, 2], [-1, -3]])
    f = a * sp.Matrix([x1, x2])
    p = sp.Matrix(2, 2, sp.symbols("p0:4"))
    p = p.subs(sp.solve(list(a.T * p + p * a + sp.eye(2)), list(p.free_symbols)))
    box = [(-1, 1), (-2, 2)]
    inverse = p.inv()
    exact = min(sp.Rational(b[1]) ** 2 / inverse[k, k] for k, b in enumerate(box))
    result = sos_lyapunov(f, [x1, x2], p, degree=2, multiplier_degree=2, box=box, iterations=0)
    assert result.claimed_level == pytest.approx(float(exact), rel=3e-3)
    assert result.claimed_level <= float(exact) * (1 + 1e-6)
    assert sp.expand(result.V - (sp.Matrix([[x1, x2]]) * p * sp.Matrix([x1, x2]))[0]) == 0
    # after V-steps the shape level β still cannot beat the box bound of p itself
    improved = sos_lyapunov(f, [x1, x2], p, degree=4, multiplier_degree=2, box=box, iterations=2)
    assert improved.shape_level <= float(exact) * (1 + 1e-3)
    assert improved.shape_level == pytest.approx(float(exact), rel=1e-2)


@pytest.mark.slow
def test_decoupled_cubic_expands_towards_the_square_roa():
    # ẋ_i = -x_i + x_i³: the ROA is exactly the open square (-1, 1)²
    x1, x2 = sp.symbols("x1 x2", real=True)
    f = sp.Matrix([-x1 + x1**3, -x2 + x2**3])
    # quadratic V = |x|²/2: the best level is the inscribed disc, 1/2
    quadratic = sos_lyapunov(f, [x1, x2], sp.eye(2) / 2, degree=2, multiplier_degree=2,
                             iterations=0)
    assert quadratic.claimed_level == pytest.approx(0.5, abs=3e-3)
    # start from a badly tilted V0 = xᵀPx, P = [[1, .8], [.8, 1]], with the shape p = |x|²:
    # the largest disc inside the square has β* = 1, V0 alone reaches less than 0.25;
    # the V-steps must grow β towards β* but never past it
    p = sp.Matrix([[1, sp.Rational(4, 5)], [sp.Rational(4, 5), 1]])
    result = sos_lyapunov(f, [x1, x2], p, degree=4, multiplier_degree=2, iterations=6,
                          shape="identity")
    first_beta = result.history[0]["beta"]
    assert first_beta < 0.25
    assert result.shape_level > 2.5 * first_beta
    assert result.shape_level <= 1.0 + 1e-3
    inside = assert_decreasing_on_sublevel(result, f, [(-1.2, 1.2), (-1.2, 1.2)])
    assert np.abs(inside).max() < 1.0, "the certified set must lie inside the true ROA"
    box = [(-1, 1), (-1, 1)]
    area = sublevel_area(result, result.claimed_level, box, grid=(201, 201))
    disc = sublevel_area(quadratic, quadratic.claimed_level, box, grid=(201, 201))
    assert disc == pytest.approx(np.pi, rel=0.02)
    # {|x|² <= β} ⊂ {V <= level} ⊂ square
    assert np.pi * result.shape_level * 0.98 < area < 4.0
    assert area > 2.5 * np.pi * first_beta
