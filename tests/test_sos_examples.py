"""The shipped SOS examples check, carry the sos settings, and have polynomial dynamics."""
from __future__ import annotations

from pathlib import Path

import pytest

from cvnl_lang.sos.model import sos_options
from cvnl_lang.sos.numpoly import polynomial_field

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "vdp10"


@pytest.mark.parametrize("name", ["vdp10_d3_sos.net", "vdp10_d4_sos.net"])
def test_sos_example_checks_and_is_polynomial(name):
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.semantics import check_model

    system, diagnostics = check_model(str(EXAMPLES / name))
    assert [d for d in diagnostics if d.severity == "error"] == []
    names = [s.name for s in system.subsystems]
    assert len(names) == 10
    for n in names:
        spec = system.lyapunov_for(n, "sos")
        assert spec is not None
        assert sos_options(spec.settings) == {"degree": 6, "multiplier_degree": 4}
    assert "reach(sos)" in system.strategy.steps
    der = derive(system)
    for n in names:
        d = der.subsystems[n]
        field = polynomial_field(d.f, d.symbols)
        assert max(sum(m) for fk in field for m in fk) == 3  # the cubic Van der Pol term
