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

from network_models import _write


@pytest.fixture
def faulted(strong3_run):
    return strong3_run


@pytest.mark.slow   # the shared run (conftest.strong3_run): the network certificate, its CCT bound
def test_the_bound_is_certified_below_the_simulated_cct_and_rechecks(faulted):
    cert, rep, out = faulted
    (fault,) = cert["faults"]
    bound = Fraction(fault["cct_bound_s"])
    (row,) = rep["faults"]
    assert 0 < bound and row["cct_simulated_s"] is not None
    assert float(bound) <= row["cct_simulated_s"]            # simulation: an independent estimate
    assert row["ratio"] == pytest.approx(float(bound) / row["cct_simulated_s"])
    # the argument here; the same certificate's leaves are re-checked with arb in
    # test_network_certificate.py::test_paper_form_fails_and_the_network_form_certifies
    report = check_certificate(cert, str(out), leaves=False)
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
