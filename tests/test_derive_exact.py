"""derive: exact Lyapunov matrices, rigorous eigenvalue enclosures, Jacobians, diagnostics; casadi vs sympy."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.compiler.ir import Bin, Num, StateIR, SubsystemIR, SystemIR, StrategyIR, Var
from cvnl_lang.compiler.passes.casadi_functions import casadi_functions
from cvnl_lang.compiler.passes.derive import derive, eigen_enclosures, solve_lyapunov_exact
from cvnl_lang.diagnostics import ModelError, Span
from ir_fixtures import MU, toy2, vdp10


@pytest.fixture(scope="module")
def der3():
    return derive(vdp10(3))


def test_exact_P_of_reversed_van_der_pol(der3):
    for k, mu_text in enumerate(MU):
        mu = sp.Rational(mu_text)
        sd = der3.subsystems[f"S{k + 1}"]
        expected = sp.Matrix([[mu / 2 + 1 / mu, -sp.Rational(1, 2)], [-sp.Rational(1, 2), 1 / mu]])
        assert sd.P == expected
        assert all(isinstance(v, sp.Rational) for v in sd.P)
        assert sd.A.T * sd.P + sd.P * sd.A == -sd.Q  # exactly
        assert sd.residual_exact == 0.0
        assert sd.residual_float < 1e-12
        assert np.allclose(sd.P_float, np.array(expected.tolist(), dtype=float), atol=1e-12)


def test_eigen_enclosures_bracket_the_eigenvalues(der3):
    for sd in der3.subsystems.values():
        ev = np.linalg.eigvalsh(np.array(sd.P.tolist(), dtype=float))
        lo, hi = sd.lam_min_P_enclosure, sd.lam_max_P_enclosure
        assert float(lo.lo) <= ev[0] <= float(lo.hi) and float(lo.hi - lo.lo) < 1e-12
        assert float(hi.lo) <= ev[-1] <= float(hi.hi)
        # exact check that the bracket contains a sign change of det(P - tI)
        t = sp.Symbol("t")
        p = (sd.P - t * sp.eye(2)).det()
        a, b = sp.Rational(lo.lo.numerator, lo.lo.denominator), sp.Rational(lo.hi.numerator, lo.hi.denominator)
        assert p.subs(t, a) * p.subs(t, b) <= 0
        assert sd.lam_min_Q_enclosure.lo <= 1 <= sd.lam_min_Q_enclosure.hi


def test_enclosure_of_irrational_eigenvalues():
    M = sp.Matrix([[2, 1], [1, 1]])  # eigenvalues (3 ± sqrt 5)/2
    lo, hi = eigen_enclosures(M)
    assert lo.lo < (3 - 5 ** 0.5) / 2 < lo.hi
    assert hi.lo < (3 + 5 ** 0.5) / 2 < hi.hi


def test_g_and_jacobians(der3):
    sd = der3.subsystems["S1"]
    x1, x2 = sd.symbols
    mu = sp.Rational("1.25")
    assert sp.simplify(sd.g[1] - mu * x1 ** 2 * x2) == 0 and sd.g[0] == 0
    assert sd.Dg == sp.Matrix([[0, 0], [2 * mu * x1 * x2, mu * x1 ** 2]])
    assert len(der3.couplings) == 19
    cd = der3.couplings[("S1", "S9")]
    y1, y2 = der3.subsystems["S9"].symbols
    m = sp.Rational("-0.04")
    assert cd.G == sp.Matrix([0, m * x1 * y2])
    assert cd.DG == sp.Matrix([[0, 0, 0, 0], [m * y2, 0, 0, m * x1]])


def _one(name, eq_x, eq_y, span=None):
    return SubsystemIR(name, None, {}, (StateIR("x", "-1", "1"), StateIR("y", "-1", "1")), {"x": eq_x, "y": eq_y},
                       span)


def test_not_hurwitz_is_a_diagnostic_at_the_subsystem():
    span = Span("m.net", 3, 1, 5, 2)
    x, y = Var("U", "x"), Var("U", "y")
    unstable = _one("U", y, Bin("+", x, y), span)  # A = [[0,1],[1,1]]: an eigenvalue > 0
    ir = SystemIR("u", (unstable,), (), (), StrategyIR())
    with pytest.raises(ModelError) as e:
        derive(ir)
    d = e.value.diagnostics[0]
    assert d.code == "E250" and d.span == span and "U" in d.message
    cx, cy = Var("C", "x"), Var("C", "y")
    centre = _one("C", cy, Bin("*", Num("-1"), cx))  # eigenvalues ±i: singular Lyapunov equation
    with pytest.raises(ModelError) as e:
        derive(SystemIR("c", (centre,), (), (), StrategyIR()))
    assert e.value.diagnostics[0].code == "E250"


def test_origin_must_be_an_equilibrium():
    x, y = Var("N", "x"), Var("N", "y")
    shifted = _one("N", Bin("-", Num("1"), x), Bin("*", Num("-1"), y))
    with pytest.raises(ModelError) as e:
        derive(SystemIR("n", (shifted,), (), (), StrategyIR()))
    assert e.value.diagnostics[0].code == "E251"


def test_lyapunov_exact_solver_on_random_stable_matrices():
    rng = np.random.default_rng(3)
    for _ in range(5):
        n = int(rng.integers(1, 4))
        A = sp.Matrix(n, n, lambda i, j: sp.Rational(int(rng.integers(-5, 6)), 4)) - 3 * sp.eye(n)
        P = solve_lyapunov_exact(A, sp.eye(n))
        assert P is not None and A.T * P + P * A == -sp.eye(n) and P == P.T


def test_derivation_json_is_exact_and_deterministic():
    a, b = derive(toy2()).dumps(), derive(toy2()).dumps()
    assert a == b
    d = json.loads(a)
    assert d["subsystems"]["B"]["P"] == [["1/2"]]
    assert d["subsystems"]["A"]["P"] == [["3/2", "1/2"], ["1/2", "1"]]
    assert [c["target"] + c["source"] for c in d["couplings"]] == ["AB", "BA"]


def test_casadi_jacobians_match_sympy_at_random_points(der3):
    ir = vdp10(3)
    fns = casadi_functions(ir, der3)
    rng = np.random.default_rng(0)
    for name, sd in der3.subsystems.items():
        Jsym = sp.lambdify(sd.symbols, sd.f.jacobian(sd.symbols), "numpy")
        fsym = sp.lambdify(sd.symbols, sd.f, "numpy")
        for _ in range(5):
            p = rng.uniform([-2.5, -5.5], [2.5, 5.5])
            assert np.allclose(np.array(fns[f"jac_f_{name}"](p)), np.array(Jsym(*p), dtype=float), atol=1e-12)
            assert np.allclose(np.array(fns[f"f_{name}"](p)).ravel(), np.array(fsym(*p), dtype=float).ravel())
    for (t, s), cd in der3.couplings.items():
        Jsym = sp.lambdify(cd.variables, cd.DG, "numpy")
        for _ in range(3):
            p = rng.uniform(-2, 2, size=4)
            Jc = np.array(fns[f"jac_G_{t}_{s}"](p[:2], p[2:]))
            assert np.allclose(Jc, np.array(Jsym(*p), dtype=float), atol=1e-12)
    # the network field is the sum of isolated fields and couplings, in IR state order
    x = rng.uniform(-1, 1, size=20)
    net = np.array(fns["network"](x)).ravel()
    expect = np.concatenate([np.array(fns[f"f_S{i}"](x[2 * i - 2:2 * i])).ravel() for i in range(1, 11)])
    for (t, s) in der3.couplings:
        ti, si = int(t[1:]), int(s[1:])
        expect[2 * ti - 2:2 * ti] += np.array(fns[f"G_{t}_{s}"](x[2 * ti - 2:2 * ti], x[2 * si - 2:2 * si])).ravel()
    assert np.allclose(net, expect)


def test_compile_writes_casadi_functions_that_load_and_agree(tmp_path):
    """`cvnlc compile` saves the casadi functions; loaded back, the network field of the (non-VdP,
    2-D + 1-D) toy agrees with the exact sympy field."""
    import casadi as ca

    from cvnl_lang.cli import main
    root = Path(__file__).resolve().parents[1]
    assert main(["compile", str(root / "examples" / "toy" / "toy2.net"), "-o", str(tmp_path)]) == 0
    names = sorted(p.name for p in (tmp_path / "casadi").glob("*.casadi"))
    assert names == sorted(["f_A.casadi", "jac_f_A.casadi", "f_B.casadi", "jac_f_B.casadi", "G_A_B.casadi",
                            "jac_G_A_B.casadi", "G_B_A.casadi", "jac_G_B_A.casadi", "network.casadi"])
    net = ca.Function.load(str(tmp_path / "casadi" / "network.casadi"))
    x, y, z = 0.3, -0.7, 0.4
    expect = [y, -x - y + 0.1 * z, -z - z ** 3 + 0.05 * z * x]
    assert np.allclose(np.array(net([x, y, z])).ravel(), expect, atol=1e-15)
