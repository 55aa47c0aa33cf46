"""SOS candidates straight from a SystemIR + Derivation (the `lyapunov sos` block)."""
from __future__ import annotations

import pytest
import sympy as sp

pytest.importorskip("cvxpy")

from cvnl_lang.compiler.ir import LyapunovIR, StrategyIR, SystemIR  # noqa: E402
from cvnl_lang.compiler.passes.derive import derive  # noqa: E402
from cvnl_lang.diagnostics import ModelError  # noqa: E402
from cvnl_lang.sos.model import polynomial_candidates, sos_candidates, sos_options  # noqa: E402
from ir_fixtures import van_der_pol  # noqa: E402


def two_equal_vdp(settings: dict) -> SystemIR:
    subs = (van_der_pol("S1", "1.25"), van_der_pol("S2", "1.25"))
    lys = (LyapunovIR("quadratic", ("S1", "S2"), {"Q": "identity"}),
           LyapunovIR("sos", ("S1", "S2"), settings))
    return SystemIR("pair", subs, (), lys, StrategyIR())


def test_quadratic_sos_level_matches_the_reference_c2_and_duplicates_are_reused():
    # degree 2 without V-steps is the quadratic certificate: the reference table's isolated
    # level for mu = 1.25 is c2 = 1.9588 (decrease on {xᵀPx <= c2}, inside the box)
    ir = two_equal_vdp({"degree": 2, "multiplier_degree": 2, "iterations": 0})
    results = sos_candidates(ir, derive(ir))
    assert set(results) == {"S1", "S2"}
    assert results["S1"].claimed_level == pytest.approx(1.9588, rel=2e-3)
    assert results["S2"].terms == results["S1"].terms and results["S2"].time_s == 0.0
    assert [str(v) for v in results["S2"].variables] == ["S2.x1", "S2.x2"]
    x1, x2 = results["S2"].variables
    mu = sp.Rational(5, 4)
    quadratic = (mu / 2 + 1 / mu) * x1**2 - x1 * x2 + x2**2 / mu
    assert sp.expand(results["S2"].V - quadratic) == 0
    assert results["S1"].polynomial_terms()[0] == ["1.425", [2, 0]]
    candidates, _ = polynomial_candidates(ir, derive(ir))
    assert candidates["S2"].kind == "polynomial"
    assert sp.expand(candidates["S2"].V - quadratic) == 0


def test_settings_are_checked():
    assert sos_options({"degree": 4, "box_margin": "0.01", "shape": "identity"}) == {
        "degree": 4, "box_margin": 0.01, "shape": "identity"}
    with pytest.raises(ModelError) as err:
        sos_options({"degre": 4, "iterations": "many"})
    assert [d.code for d in err.value.diagnostics] == ["E341", "E341"]
    assert "unknown `lyapunov sos` setting `degre`" in err.value.diagnostics[0].message


def test_sdp_results_are_stored_and_reused_by_identity(tmp_path):
    ir = two_equal_vdp({"degree": 2, "multiplier_degree": 2, "iterations": 0})
    first = sos_candidates(ir, derive(ir), cache_dir=tmp_path)
    stored = list(tmp_path.glob("sos-*.json"))
    assert len(stored) == 1  # the two equal subsystems share one SDP and one file
    again = sos_candidates(ir, derive(ir), cache_dir=tmp_path)
    assert again["S1"].terms == first["S1"].terms and again["S1"].time_s == 0.0
    assert again["S1"].claimed_level == first["S1"].claimed_level
    assert [str(v) for v in again["S2"].variables] == ["S2.x1", "S2.x2"]
    # other dynamics are another identity: not taken from the store
    other = SystemIR("pair", (van_der_pol("S1", "1.3"),), (), (LyapunovIR("quadratic", ("S1",), {"Q": "identity"}),
                     LyapunovIR("sos", ("S1",), {"degree": 2, "multiplier_degree": 2, "iterations": 0})), StrategyIR())
    fresh = sos_candidates(other, derive(other), cache_dir=tmp_path)
    assert fresh["S1"].time_s > 0.0 and len(list(tmp_path.glob("sos-*.json"))) == 2
