"""Slack between a node and an edge in the network certificate: a line with an operating angle
(K (sin(z + a) - sin a)) has a share of V' that turns positive beyond its force's peak, inside a
box the nodes' decrease can still cover. Moving some of the nodes' decrease to the edge keeps the
whole box (issue 28: larger certified sets of grids). Cross-checked by sampling V' of the whole
network, independent of the split; forged slacks are rejected.
"""
from __future__ import annotations

import copy
import json
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.cli import main
from cvnl_lang.verify.check import check_certificate

from network_models import certified_V

TWO = """
network two {
  subsystem G1 {
    state delta in [-1.5, 1.5]
    state omega in [-4, 4]
    der delta = omega
    der omega = -0.5 * omega - sin(delta)
  }
  subsystem G2 {
    state delta in [-1.5, 1.5]
    state omega in [-4, 4]
    der delta = omega
    der omega = -0.5 * omega - sin(delta)
  }
  # K (sin(x + a) - sin a) both ways, K = 0.6, a = 0.4 (cos a = 0.921061, sin a = 0.389418)
  coupling G1 <- G2: der omega += 0.6 * (0.921061 * sin(source.delta - target.delta) + 0.389418 * (cos(source.delta - target.delta) - 1))
  coupling G2 <- G1: der omega += 0.6 * (0.921061 * sin(source.delta - target.delta) - 0.389418 * (cos(source.delta - target.delta) - 1))
  lyapunov quadratic { Q = identity }
  verify { certificate = network }
}
"""


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    d = tmp_path_factory.mktemp("two")
    (d / "two.net").write_text(TWO)
    out = d / "out"
    assert main(["verify", str(d / "two.net"), "-o", str(out), "--no-estimates", "--no-plots"]) == 0
    return json.loads((out / "certificate.json").read_text()), out, d


def test_the_edge_borrows_decrease_and_the_whole_domain_is_kept(two, monkeypatch, tmp_path):
    cert, out, d = two
    nc = cert["network_certificate"]
    (edge,) = nc["edges"]
    assert nc["box_scale"] == "1" and all(Fraction(s) > 0 for s in edge["slack"])
    report = check_certificate(cert, str(out), leaves=True)
    assert report.ok, report.failure
    # without the slack the plan has to shrink the box: the slack is what kept it
    import cvnl_lang.verify.steps.network as N
    monkeypatch.setattr(N, "edge_slack", lambda *a: None)
    assert main(["verify", str(d / "two.net"), "-o", str(tmp_path / "plain"), "--no-estimates", "--no-plots"]) == 0
    plain = json.loads((tmp_path / "plain" / "certificate.json").read_text())["network_certificate"]
    assert Fraction(plain["box_scale"]) < 1 and Fraction(plain["level"]) < Fraction(nc["level"])


def test_v_decreases_on_the_set_whatever_the_split(two):
    cert, _, _ = two
    nc = cert["network_certificate"]
    syms, V, _, field = certified_V(cert)
    grad = sp.lambdify(syms, [sp.diff(V, s) for s in syms], "numpy")
    Vf = sp.lambdify(syms, V, "numpy")
    lo = np.array([float(Fraction(nc["boxes"][str(s).split(".")[0]][str(s).split(".")[1]][0])) for s in syms])
    hi = np.array([float(Fraction(nc["boxes"][str(s).split(".")[0]][str(s).split(".")[1]][1])) for s in syms])
    X = lo + (hi - lo) * np.random.default_rng(1).random((40000, len(syms)))
    X = X[np.asarray(Vf(*X.T)) <= float(Fraction(nc["level"]))]
    assert len(X) > 1000
    dV = np.sum(np.stack(grad(*X.T), axis=1) * field(X), axis=1)
    assert float(dV.max()) < 0


def test_forged_slacks_are_rejected(two):
    cert, out, _ = two
    forged = copy.deepcopy(cert)                   # a negative slack
    forged["network_certificate"]["edges"][0]["slack"][0] = "-1"
    report = check_certificate(forged, str(out), leaves=False)
    assert not report.ok and ">= 0" in report.failure
    forged = copy.deepcopy(cert)                   # more moved to the edge than the answers show
    s = forged["network_certificate"]["edges"][0]["slack"]
    s[:] = [str(Fraction(x) * 2) for x in s]
    report = check_certificate(forged, str(out), leaves=False)
    assert not report.ok and "no answer" in report.failure
    forged = copy.deepcopy(cert)                   # no slack at all: the edge piece answered is another claim
    forged["network_certificate"]["edges"][0]["slack"] = ["0", "0"]
    report = check_certificate(forged, str(out), leaves=False)
    assert not report.ok and "no answer" in report.failure
