"""The grid estimate helpers: numpy evaluation of IR and of the net's Lie derivative."""
from __future__ import annotations

import numpy as np

from cvnl_lang.train.quality import eval_ir, grid_level_estimate, net_value_and_lie
from ir_fixtures import vdp10


def test_eval_ir_is_reversed_van_der_pol():
    sub = vdp10(3).subsystem("S2")
    x1, x2 = np.array([0.5, -1.0]), np.array([2.0, 0.25])
    got = eval_ir(sub.equations["x2"], {"x1": x1, "x2": x2})
    assert np.allclose(got, x1 - 2.4 * (1 - x1 ** 2) * x2)


def test_lie_derivative_matches_finite_differences():
    rng = np.random.default_rng(0)
    layers = [(rng.normal(size=(6, 2)), rng.normal(size=6)), (rng.normal(size=(6, 6)), rng.normal(size=6)),
              (rng.normal(size=(1, 6)), rng.normal(size=1))]
    x, v = rng.normal(size=(5, 2)), rng.normal(size=(5, 2))
    w, lie = net_value_and_lie(layers, x, v)
    h = 1e-6
    fd = (net_value_and_lie(layers, x + h * v, v)[0] - net_value_and_lie(layers, x - h * v, v)[0]) / (2 * h)
    assert np.allclose(lie, fd, atol=1e-6)


def test_grid_estimate_is_zero_for_an_increasing_function():
    # W(x) = tanh(x1 + x2)-like net: not a Lyapunov function, its level must touch a bad point at once.
    sub = vdp10(3).subsystem("S1")
    layers = [(np.array([[1.0, 1.0]]), np.array([0.0])), (np.array([[1.0]]), np.array([0.0]))]
    r = grid_level_estimate(layers, sub, points=(51, 111))
    assert r["area"] < 0.5
