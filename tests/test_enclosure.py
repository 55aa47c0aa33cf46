"""The validated enclosure of an ODE trajectory around a float proposal (verify/arb/enclosure.py).

Checked against exact solutions: every step's box holds the true state at every sampled time of
the step, also when the proposal is wrong; the walk stops where the region test first fails.
"""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.verify.arb.enclosure import enclose, region_test

x, y = sp.symbols("x y", real=True)


def _rk4(f, x0, h, steps):
    pts = [np.array(x0, dtype=float)]
    for _ in range(steps):
        p = pts[-1]
        k1 = f(p); k2 = f(p + h / 2 * k1); k3 = f(p + h / 2 * k2); k4 = f(p + h * k3)
        pts.append(p + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
    return np.array(pts)


def _holds(boxes, exact, h, samples=7):
    for k, box in enumerate(boxes):
        for s in np.linspace(0, 1, samples):
            point = exact((k + s) * h)
            for (lo, hi), v in zip(box, point):
                if not lo <= v <= hi:
                    return False
    return True


def test_boxes_hold_the_exact_solution_and_the_walk_stops_at_the_level():
    F = [1 - x]                                   # x(t) = 1 - exp(-t) from x(0) = 0
    h = Fraction(1, 200)
    pts = _rk4(lambda p: 1 - p, [0.0], float(h), 400)
    box = {x: (Fraction(-1), Fraction(2))}
    enc = enclose([x], F, sp.Matrix(F).jacobian([x]), [[1.0]], h, pts, region_test([x], x, Fraction(1, 2), box))
    t = enc.steps_passed * float(h)
    assert t <= math.log(2) and t > math.log(2) - 0.02     # x = 1/2 at t = ln 2
    assert "V may exceed the level" in enc.stop
    assert _holds(enc.boxes, lambda t: [1 - math.exp(-t)], float(h))


def test_a_wrong_proposal_gives_wider_boxes_that_still_hold_the_solution():
    F = [y + 1, -x]                               # from the origin: x = sin t, y = cos t - 1
    h = Fraction(1, 100)
    pts = _rk4(lambda p: np.array([p[1] + 1, -p[0]]), [0.0, 0.0], float(h), 300)
    pts[150] += 1e-3                              # one point off the trajectory
    box = {x: (Fraction(-3), Fraction(3)), y: (Fraction(-3), Fraction(3))}
    enc = enclose([x, y], F, sp.Matrix(F).jacobian([x, y]), [[1.0, 0.0], [0.0, 1.0]], h, pts,
                  region_test([x, y], x * 0, Fraction(1), box))
    assert enc.steps_passed == 300
    assert _holds(enc.boxes, lambda t: [math.sin(t), math.cos(t) - 1], float(h))
    jump = enc.errors[150] - enc.errors[148]              # the bad point shows in the error bound
    assert jump > 1e-3 > 10 * (enc.errors[100] - enc.errors[99])


def test_a_singular_norm_is_refused():
    F = [1 - x]
    pts = _rk4(lambda p: 1 - p, [0.0], 0.01, 10)
    with pytest.raises((ZeroDivisionError, ValueError)):
        enclose([x], F, sp.Matrix(F).jacobian([x]), [[0.0]], Fraction(1, 100), pts,
                region_test([x], x, Fraction(1, 2), {x: (Fraction(-1), Fraction(2))}))
