"""The network certificate's level counts what the neighbours add on a face, and the CCT bound's
multipliers (issue 28: larger certified sets of grids, larger certified clearing times).

Each claim is cross-checked independently: V sampled on the boundary of D is above the level, and
V along the simulated fault-on trajectory stays at most the level until the certified bound.
Forged via-answers, levels and multipliers are rejected.
"""
from __future__ import annotations

import copy
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.compiler.ir import SystemIR
from cvnl_lang.verify.check import check_certificate
from cvnl_lang.verify.simulate import network_field
from cvnl_lang.verify.steps.fault import comparison_time

from network_models import certified_V


def _V(cert):
    syms, V, post, _ = certified_V(cert)
    return syms, sp.lambdify(syms, V, "numpy"), post


def _box(cert, syms):
    boxes = cert["network_certificate"]["boxes"]
    lo, hi = [], []
    for s in syms:
        n, state = str(s).split(".", 1)
        a, b = boxes[n][state]
        lo.append(float(Fraction(a)))
        hi.append(float(Fraction(b)))
    return np.array(lo), np.array(hi)


@pytest.mark.slow   # the shared run (conftest.strong3_run)
def test_neighbours_raise_the_level_and_v_is_above_it_on_the_boundary(strong3_run):
    cert, _, _ = strong3_run
    nc = cert["network_certificate"]
    level = Fraction(nc["level"])
    bounds = nc["face_bounds"]
    own = min(Fraction(b["own"]) for b in bounds)
    assert level < min(Fraction(b["total"]) for b in bounds)
    assert level > own          # the neighbours' terms lifted the least face bound above the storages' own
    assert any(Fraction(v) > 0 for b in bounds for v in b["via"].values())
    # independent: V at 20000 random points of D's boundary (one state at an end, the rest uniform)
    syms, V, _ = _V(cert)
    lo, hi = _box(cert, syms)
    rng = np.random.default_rng(0)
    X = lo + (hi - lo) * rng.random((20000, len(syms)))
    face = rng.integers(0, len(syms), 20000)
    side = rng.integers(0, 2, 20000)
    X[np.arange(20000), face] = np.where(side == 1, hi[face], lo[face])
    assert float(np.min(V(*X.T))) > float(level)


@pytest.mark.slow
def test_v_stays_in_the_set_until_the_certified_clearing_time(strong3_run):
    cert, _, _ = strong3_run
    (fault,) = cert["faults"]
    assert any(Fraction(m) > 0 for m in fault["multipliers"])
    t_star = float(Fraction(fault["cct_bound_s"]))
    syms, V, post = _V(cert)
    fm = {f["name"]: f for f in post.strategy.options["faults"]}[fault["name"]]
    _, during = network_field(SystemIR.from_json(fm["model"]))
    x, dt, t = np.zeros((1, len(syms))), 1e-4, 0.0
    while t < t_star:                                  # RK4 of the fault-on system from the operating point
        k1 = during(x); k2 = during(x + dt / 2 * k1); k3 = during(x + dt / 2 * k2); k4 = during(x + dt * k3)
        x, t = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), t + dt
        assert float(V(*x[0])) <= float(Fraction(cert["network_certificate"]["level"]))


def test_the_midpoint_rate_is_used_only_where_the_band_is_climbed():
    levels, mus = [Fraction(1), Fraction(4)], [Fraction(2), Fraction(1)]
    sups = [Fraction(3), Fraction(5)]                  # C = 1 and 1: the rate bound is mu V + C > 0 throughout
    t = comparison_time(levels, sups, mus)
    assert t == Fraction(1, 2) + Fraction(3, 1 * Fraction(5, 2) + 1)
    # the exact ∫ dV / (mu V + C) is larger (ln y >= 2 (y - 1) / (y + 1))
    exact = np.log(3) / 2 + np.log(5 / 2)
    assert float(t) <= exact
    # mu v_{k-1} + C <= 0: the top rate, as without a multiplier
    assert comparison_time([Fraction(1), Fraction(4)], [Fraction(3), Fraction(1)], [Fraction(0), Fraction(1)]) == \
        1 / Fraction(3) + 3 / Fraction(1)


@pytest.mark.slow
def test_forged_face_terms_and_multipliers_are_rejected(strong3_run):
    cert, _, out = strong3_run
    nc = "network_certificate"
    forged = copy.deepcopy(cert)       # the neighbours' answers withheld: the level is above the own bounds
    forged["obligations"] = [e for e in forged["obligations"] if ".via." not in e["id"]]
    report = check_certificate(forged, str(out), leaves=False)
    assert not report.ok and "network level" in report.failure

    forged = copy.deepcopy(cert)       # a negative multiplier (V' <= mu V + ... would not bound V' above)
    forged["faults"][0]["multipliers"][0] = "-1"
    report = check_certificate(forged, str(out), leaves=False)
    assert not report.ok and "multiplier" in report.failure

    forged = copy.deepcopy(cert)       # another multiplier: its pieces are other queries than those answered
    k = next(i for i, m in enumerate(forged["faults"][0]["multipliers"]) if Fraction(m) > 0)
    forged["faults"][0]["multipliers"][k] = str(Fraction(forged["faults"][0]["multipliers"][k]) * 2)
    report = check_certificate(forged, str(out), leaves=False)
    assert not report.ok and "no answer" in report.failure

    forged = copy.deepcopy(cert)       # a via answer's bound lowered: its leaves no longer show it
    via = next(e for e in forged["obligations"] if ".via." in e["id"])
    via["bound"] = str(Fraction(via["bound"]) - 1)
    report = check_certificate(forged, str(out), leaves=True)
    assert not report.ok and via["id"] in report.failure and "below what its leaves prove" in report.failure
    assert cert[nc]["level"] == forged[nc]["level"]


@pytest.mark.slow
def test_the_enclosure_rechecks_and_forged_enclosures_are_rejected(strong3_run):
    from cvnl_lang.verify.bnb_format import decode_array, encode_array
    cert, rep, out = strong3_run
    (fault,) = cert["faults"]
    enc = fault["enclosure"]
    assert Fraction(fault["cct_bound_s"]) == max(Fraction(enc["bound_s"]), Fraction(fault["comparison_bound_s"]))
    assert float(Fraction(enc["bound_s"])) <= rep["faults"][0]["cct_simulated_s"]
    report = check_certificate(cert, str(out), leaves=False)
    assert report.ok, report.failure
    assert any("validated enclosure" in c for c in report.conclusions)

    def forged(change):
        f = copy.deepcopy(cert)
        change(f["faults"][0]["enclosure"], f["faults"][0])
        return check_certificate(f, str(out), leaves=False)

    def later(e, f):                               # a bound beyond the boxes that stay in R
        e["bound_s"] = f["cct_bound_s"] = str(Fraction(e["bound_s"]) * 2)
    r = forged(later)
    assert not r.ok and "exceeds" in r.failure

    def moved_start(e, f):                          # a proposal that does not start at the operating point
        p = decode_array(e["points"]).copy(); p[0, 0] = 1e-9; e["points"] = encode_array(p)
    r = forged(moved_start)
    assert not r.ok and "operating point" in r.failure

    def bent(e, f):                                 # a proposal bent away half-way: its boxes leave R earlier
        p = decode_array(e["points"]).copy(); p[len(p) // 2:, 0] += 0.5; e["points"] = encode_array(p)
        f["cct_bound_s"] = e["bound_s"]
    r = forged(bent)
    assert not r.ok and "exceeds" in r.failure

    def singular(e, f):                             # a norm that is no norm
        e["norm"] = [[0.0] * len(e["norm"]) for _ in e["norm"]]
    r = forged(singular)
    assert not r.ok and "enclosure" in r.failure

    def no_argument(e, f):
        del f["enclosure"]
        for k in ("levels", "sups", "multipliers"):
            f.pop(k)
    r = forged(no_argument)
    assert not r.ok and "no argument" in r.failure


@pytest.mark.slow
def test_a_pushed_mass_chain_gets_an_enclosure_bound_too(tmp_path):
    """Not a grid: three cells of two masses (4-D subsystems), a constant push on cell 1's first mass
    while the "fault" lasts. The enclosure bounds how long the push may last, V stays in R until then."""
    from pathlib import Path
    from cvnl_lang.cli import main
    import json
    text = Path(__file__).parents[1].joinpath("examples/mechanics/mass_chain.net").read_text()
    post = text.replace("verify { solver = builtin; steps = [local, reach(quadratic)]; level_search = uniform }",
                        'verify { solver = builtin; steps = [local, reach(quadratic)]; level_search = uniform; '
                        'faults = "chain_push.net" }')
    pushed = (text.replace("template TwoMassCell(m1, m2, s, g1, g2, c1, c2, p_max = 2, v_max = 3)",
                           "template TwoMassCell(m1, m2, s, g1, g2, c1, c2, p_max = 2, v_max = 3, push = 0)")
                  .replace("der v1 = (-g1 * p1 - s * (p1 - p2) - c1 * v1) / m1",
                           "der v1 = (-g1 * p1 - s * (p1 - p2) - c1 * v1 + push) / m1")
                  .replace("c1 = c1[i], c2 = c2[i])", "c1 = c1[i], c2 = c2[i], push = push[i])")
                  .replace("network mass_chain {", "network chain_push {\n  param push = [3, 0, 0]")
                  .replace("lyapunov quadratic { }\n", "")
                  .replace("verify { solver = builtin; steps = [local, reach(quadratic)]; level_search = uniform }",
                           "verify { system = fault_on }"))
    (tmp_path / "chain.net").write_text(post)
    (tmp_path / "chain_push.net").write_text(pushed)
    out = tmp_path / "out"
    assert main(["verify", str(tmp_path / "chain.net"), "-o", str(out), "--no-estimates", "--no-plots"]) == 0
    cert = json.loads((out / "certificate.json").read_text())
    (fault,) = cert["faults"]
    assert fault["ok"] and fault["method"] == "enclosure"
    t_star = Fraction(fault["cct_bound_s"])
    assert 0 < t_star < 5
    report = check_certificate(cert, str(out), leaves=False)
    assert report.ok, report.failure
    syms, V, post_ir = _V(cert)
    fm = {f["name"]: f for f in post_ir.strategy.options["faults"]}[fault["name"]]
    _, during = network_field(SystemIR.from_json(fm["model"]))
    x, dt, t, level = np.zeros((1, len(syms))), 1e-3, 0.0, float(Fraction(cert["network_certificate"]["level"]))
    while t < float(t_star):
        k1 = during(x); k2 = during(x + dt / 2 * k1); k3 = during(x + dt / 2 * k2); k4 = during(x + dt * k3)
        x, t = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), t + dt
        assert float(V(*x[0])) <= level
    for _ in range(int(0.2 / dt)):                    # and it does leave soon after: the bound is not vacuous
        k1 = during(x); k2 = during(x + dt / 2 * k1); k3 = during(x + dt / 2 * k2); k4 = during(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert float(V(*x[0])) > level
