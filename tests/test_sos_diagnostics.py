"""Inputs SOS synthesis cannot use are diagnostics (E340, E341), never tracebacks."""
from __future__ import annotations

import json
from fractions import Fraction

import pytest
import sympy as sp

from cvnl_lang.diagnostics import ModelError
from cvnl_lang.sos import SOSResult
from cvnl_lang.sos.numpoly import polynomial_field
from cvnl_lang.sos.result import decimal_text, exact_decimal, rounded_terms

x1, x2 = sp.symbols("S1.x1 S1.x2", real=True)
P = sp.eye(2)


def codes(excinfo) -> list[str]:
    return [d.code for d in excinfo.value.diagnostics]


@pytest.mark.parametrize("bad", [sp.sin(x1), sp.tanh(x2) * x1, x1 / (1 + x2**2), sp.sqrt(x1)])
def test_non_polynomial_dynamics_is_E340(bad):
    f = sp.Matrix([-x2, -x1 + bad])
    with pytest.raises(ModelError) as err:
        polynomial_field(f, [x1, x2])
    assert codes(err) == ["E340"]
    diag = err.value.diagnostics[0]
    assert "S1.x2" in diag.message and "polynomial" in diag.message
    assert diag.hint and "neural" in diag.hint


def test_non_polynomial_rejected_before_any_sdp():
    pytest.importorskip("cvxpy")
    from cvnl_lang.sos import sos_lyapunov
    f = sp.Matrix([-x1 + sp.sin(x2), sp.exp(x1) - 1])
    with pytest.raises(ModelError) as err:
        sos_lyapunov(f, [x1, x2], P)
    assert codes(err) == ["E340", "E340"]  # both components reported at once


def test_free_parameter_is_E340():
    a = sp.Symbol("a")
    with pytest.raises(ModelError) as err:
        polynomial_field(sp.Matrix([-a * x1, -x2]), [x1, x2])
    assert codes(err) == ["E340"] and "'a'" in err.value.diagnostics[0].message


def test_exact_coefficients_are_kept():
    field = polynomial_field(sp.Matrix([-x2, x1 - sp.Rational(5, 4) * (1 - x1**2) * x2]),
                             [x1, x2])
    assert field[1] == {(1, 0): 1, (0, 1): Fraction(-5, 4), (2, 1): Fraction(5, 4)}


@pytest.mark.parametrize("kwargs, fragment", [
    ({"P": sp.Matrix([[1, 0], [0, -1]])}, "positive definite"),
    ({"box": [(-1, 1), (0, 2)]}, "lo < 0 < hi"),
    ({"degree": 5}, "even"),
    ({"shape": "round"}, "unknown shape"),
])
def test_unusable_inputs_are_E341(kwargs, fragment):
    pytest.importorskip("cvxpy")
    from cvnl_lang.sos import sos_lyapunov
    args = {"P": P, **kwargs}
    with pytest.raises(ModelError) as err:
        sos_lyapunov(sp.Matrix([-x1, -x2]), [x1, x2], **args)
    assert codes(err) == ["E341"]
    assert fragment in err.value.diagnostics[0].message


def test_origin_must_be_an_equilibrium():
    pytest.importorskip("cvxpy")
    from cvnl_lang.sos import sos_lyapunov
    with pytest.raises(ModelError) as err:
        sos_lyapunov(sp.Matrix([-x1 + 1, -x2]), [x1, x2], P)
    assert codes(err) == ["E341"] and "equilibrium" in err.value.diagnostics[0].message


def test_rounding_is_exact_decimal_and_round_trips(tmp_path):
    c = exact_decimal(0.1234567890123456)
    assert c == Fraction("0.123456789012")
    assert decimal_text(c) == "0.123456789012"
    assert decimal_text(Fraction(-3, 2)) == "-1.5"
    terms = rounded_terms({(2, 0): 1.5, (1, 1): -0.25, (0, 2): 1e-15, (4, 0): 2.0e-3})
    assert [m for _, m in terms] == [(2, 0), (1, 1), (4, 0)]  # 1e-15 is dropped as noise
    result = SOSResult((x1, x2), terms, 1.25, 0.5, [{"iteration": 0}])
    assert sp.expand(result.V - (sp.Rational(3, 2) * x1**2 - x1 * x2 / 4
                                 + sp.Rational(1, 500) * x1**4)) == 0
    out = tmp_path / "v.json"
    result.write_json(out)
    data = json.loads(out.read_text())
    assert data["terms"] == [["1.5", [2, 0]], ["-0.25", [1, 1]], ["0.002", [4, 0]]]
    assert data["variables"] == ["S1.x1", "S1.x2"] and data["claimed_level"] == 1.25
    assert [p.name for p in tmp_path.iterdir()] == ["v.json"]  # no temp file left behind
