"""Certified critical-clearing-time bounds from the network certificate (issue 28, item 2).

A strong three-machine grid with a fault at G1's terminal (G1 accelerates alone while it lasts;
its lines carry nothing): the certified bound is positive, below the simulated CCT, re-checked by
`cvnlc recheck`, and forged bounds, levels or fault models are rejected.
"""
from __future__ import annotations

import copy
import json
from fractions import Fraction

import pytest

from cvnl_lang.cli import main
from cvnl_lang.verify.check import check_certificate

from test_network_certificate import STRONG3

FAULT_G1 = """
network strong3_fault_g1 {
  subsystem G1 {
    state delta in [-1.5, 1.5]
    state omega in [-3, 3]
    der delta = omega
    der omega = -0.4 * omega + 3
  }
  subsystem G2 {
    state delta in [-1.5, 1.5]
    state omega in [-3, 3]
    der delta = omega
    der omega = -0.4 * omega - (0.95 / 1.5) * sin(delta)
  }
  subsystem G3 {
    state delta in [-1.5, 1.5]
    state omega in [-3, 3]
    der delta = omega
    der omega = -0.5 * omega - 1.05 * sin(delta)
  }
  coupling G2 <- G3: der omega += (0.6 / 1.5) * sin(source.delta - target.delta)
  coupling G3 <- G2: der omega += 0.6 * sin(source.delta - target.delta)
  verify { system = fault_on }
}
"""


def _write(tmp_path, fault_text=FAULT_G1):
    (tmp_path / "strong3_fault_g1.net").write_text(fault_text)
    model = tmp_path / "strong3.net"
    model.write_text(STRONG3.replace("level_search = uniform",
                                     'level_search = uniform\n    faults = "strong3_fault_g1.net"'))
    return model


@pytest.fixture(scope="module")
def faulted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cct")
    model = _write(tmp)
    out = tmp / "out"
    assert main(["verify", str(model), "-o", str(out), "--no-estimates", "--no-plots"]) == 0
    return json.loads((out / "certificate.json").read_text()), json.loads((out / "report.json").read_text()), out


@pytest.mark.slow   # about 25 s: the network certificate, 36 constrained sups, 3000 simulated clearing times
def test_the_bound_is_certified_below_the_simulated_cct_and_rechecks(faulted):
    cert, rep, out = faulted
    (fault,) = cert["faults"]
    bound = Fraction(fault["cct_bound_s"])
    (row,) = rep["faults"]
    assert 0 < bound and row["cct_simulated_s"] is not None
    assert float(bound) <= row["cct_simulated_s"]            # simulation: an independent estimate
    assert row["ratio"] == pytest.approx(float(bound) / row["cct_simulated_s"])
    report = check_certificate(cert, str(out))
    assert report.ok, report.failure
    assert any("fault strong3_fault_g1" in c for c in report.conclusions)


@pytest.mark.slow
def test_forged_bounds_levels_and_fault_models_are_rejected(faulted):
    cert, _, out = faulted

    forged = copy.deepcopy(cert)                              # a bound above what the sups give
    forged["faults"][0]["cct_bound_s"] = str(Fraction(forged["faults"][0]["cct_bound_s"]) * 2)
    report = check_certificate(forged, str(out), leaves=False)
    assert not report.ok and "exceeds the derived" in report.failure

    forged = copy.deepcopy(cert)                              # a band beyond the certified level
    forged["faults"][0]["levels"][-1] = str(Fraction(forged["network_certificate"]["level"]) * 2)
    report = check_certificate(forged, str(out), leaves=False)
    assert not report.ok and "levels" in report.failure

    forged = copy.deepcopy(cert)                              # a fault that accelerates G1 twice as hard
    fm = forged["model"]["strategy"]["options"]["faults"][0]["model"]
    eq = fm["subsystems"][0]["equations"]["omega"]
    fm["subsystems"][0]["equations"]["omega"] = {"op": "+", "args": [eq, {"num": "3"}]}
    report = check_certificate(forged, str(out), leaves=False)
    assert not report.ok and "no answer" in report.failure


def test_a_fault_on_model_is_not_verified_alone_and_a_missing_one_is_named(tmp_path, capsys):
    model = _write(tmp_path)
    assert main(["verify", str(tmp_path / "strong3_fault_g1.net"), "-o", str(tmp_path / "o")]) == 3
    assert "E309" in capsys.readouterr().err
    (tmp_path / "strong3_fault_g1.net").unlink()
    assert main(["check", str(model)]) == 3
    err = capsys.readouterr().err
    assert "E308" in err and "strong3_fault_g1.net" in err
