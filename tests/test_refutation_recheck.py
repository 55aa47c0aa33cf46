"""A refutation is found before the steps and re-derived by `cvnlc recheck`; forgeries are rejected.

The networks are unstable although each subsystem is stable alone: three swing machines (2-D) with
one line of negative coefficient, three first-order subsystems (1-D) with a destabilising two-way
coupling, and a one-way ring of first-order subsystems whose unstable mode is complex.
"""
import copy
import json
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.cli import main
from cvnl_lang.compiler.load import load_ir
from cvnl_lang.verify.check import check_certificate
from cvnl_lang.verify.check.model import read_model
from cvnl_lang.verify.check import refutation
from cvnl_lang.verify.check.refutation import eigenvalue_in_box, network_linearisation

# machines (m, d, k) = (2, 0.8, 1.2), (1.5, 0.6, 1), (1, 0.5, 0.9); lines K12 = 0.2, K23 = 0.15 and
# K13 = {k13}: omega_i' = -(d_i/m_i) omega_i - (k_i/m_i) sin(delta_i) + sum_j (K_ij/m_i) sin(delta_j - delta_i).
# With K13 = -1 the stiffness diag(k) + Laplacian(K) has a negative eigenvalue: a real unstable mode
GRID = """network grid3 {{
  subsystem G1 {{
    state delta in [-1, 1]
    state omega in [-1, 1]
    der delta = omega
    der omega = -0.4 * omega - 0.6 * sin(delta)
  }}
  subsystem G2 {{
    state delta in [-1, 1]
    state omega in [-1, 1]
    der delta = omega
    der omega = -0.4 * omega - (2 / 3) * sin(delta)
  }}
  subsystem G3 {{
    state delta in [-1, 1]
    state omega in [-1, 1]
    der delta = omega
    der omega = -0.5 * omega - 0.9 * sin(delta)
  }}
  coupling G1 <- G2: der omega += 0.1 * sin(G2.delta - G1.delta)
  coupling G2 <- G1: der omega += (2 / 15) * sin(G1.delta - G2.delta)
  coupling G2 <- G3: der omega += 0.1 * sin(G3.delta - G2.delta)
  coupling G3 <- G2: der omega += 0.15 * sin(G2.delta - G3.delta)
  coupling G1 <- G3: der omega += {g1} * sin(G3.delta - G1.delta)
  coupling G3 <- G1: der omega += {g3} * sin(G1.delta - G3.delta)
  lyapunov quadratic {{ Q = identity }}
  verify {{ steps = [local, reach(quadratic)] }}
}}
"""
UNSTABLE_GRID = GRID.format(g1="-0.5", g3="-1")
STABLE_GRID = GRID.format(g1="0.05", g3="0.1")

# A <- B and B <- A: the block [[-1, 2], [1.5, -2]] has det -1 < 0, so an eigenvalue
# (-3 + sqrt(13)) / 2 ≈ 0.303 > 0; C is stable and weakly coupled (with it, ≈ 0.308)
CHAIN = """network chain1 {
  subsystem A {
    state x in [-1, 1]
    der x = -x - x^3
  }
  subsystem B {
    state x in [-1, 1]
    der x = -2 * x + x^2
  }
  subsystem C {
    state z in [-1, 1]
    der z = -z
  }
  coupling A <- B: der x += 2 * sin(B.x)
  coupling B <- A: der x += 1.5 * tanh(A.x)
  coupling C <- B: der z += 0.2 * B.x
  coupling B <- C: der x += 0.1 * atan(C.z)
  lyapunov quadratic { Q = identity }
  verify { steps = [local, reach(quadratic)] }
}
"""

# x_i' = -x_i - x_i^3 - 3 x_{i-1}: eigenvalues -1 - 3 w for the cube roots of unity w, so
# 0.5 ± 2.598i are unstable and complex
RING = """network ring1 {
  subsystem R1 {
    state x in [-1, 1]
    der x = -x - x^3
  }
  subsystem R2 {
    state x in [-1, 1]
    der x = -x - x^3
  }
  subsystem R3 {
    state x in [-1, 1]
    der x = -x - x^3
  }
  coupling R2 <- R1: der x += -3 * R1.x
  coupling R3 <- R2: der x += -3 * R2.x
  coupling R1 <- R3: der x += -3 * R3.x
  lyapunov quadratic { Q = identity }
  verify { steps = [local, reach(quadratic)] }
}
"""
# x_i' = -x_i - 1.5 (x_{i-1} + x_{i+1}) on a ring of three: the ring's eigenvalue -1 is double, so
# the unstable eigenvalue 0.5 is double too (Krawczyk needs a simple one; the pipeline falls back to
# the characteristic polynomial, the checker's Gershgorin discs come as a pair)
DOUBLE = """network double1 {
  subsystem D1 {
    state x in [-1, 1]
    der x = -x - x^3
  }
  subsystem D2 {
    state x in [-1, 1]
    der x = -x - x^3
  }
  subsystem D3 {
    state x in [-1, 1]
    der x = -x - x^3
  }
  coupling D1 <- D2: der x += -1.5 * D2.x
  coupling D2 <- D1: der x += -1.5 * D1.x
  coupling D2 <- D3: der x += -1.5 * D3.x
  coupling D3 <- D2: der x += -1.5 * D2.x
  coupling D3 <- D1: der x += -1.5 * D1.x
  coupling D1 <- D3: der x += -1.5 * D3.x
  lyapunov quadratic { Q = identity }
  verify { steps = [local, reach(quadratic)] }
}
"""
NETWORKS = {"grid": UNSTABLE_GRID, "chain": CHAIN, "ring": RING, "double": DOUBLE}


def _model_path(tmp_path, name: str, text: str):
    path = tmp_path / f"{name}.net"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def refuted(tmp_path_factory):
    """name -> (exit code, output directory, certificate) of `cvnlc verify` on each network."""
    runs = {}
    for name, text in NETWORKS.items():
        tmp = tmp_path_factory.mktemp(name)
        out = tmp / "out"
        rc = main(["verify", str(_model_path(tmp, name, text)), "-o", str(out), "--no-plots", "--no-estimates",
                   "--jobs", "1"])
        runs[name] = (rc, out, json.loads((out / "certificate.json").read_text()))
    return runs


def _recheck(cert: dict, tmp_path):
    return check_certificate(cert, str(tmp_path))


@pytest.mark.parametrize("name", list(NETWORKS))
def test_unstable_network_is_refuted_before_the_steps(refuted, name):
    rc, _out, cert = refuted[name]
    assert rc == 1 and cert["result"] == "refuted"
    assert cert["steps"] == [] and cert["isolated"] == {}    # no step ran: refuted up front
    lin = cert["linearisation"]
    assert lin["stage"] == "before the steps" and lin["proved_unstable"] is True
    record = lin["refutation"]
    assert record["linearisation"]["states"][0].endswith((".delta", ".x"))
    assert any(n.startswith("refuted:") for n in cert["notes"])


def test_the_stated_eigenvalues_are_the_expected_ones(refuted):
    chain = refuted["chain"][2]["linearisation"]["rightmost"]
    expected = max(np.linalg.eigvals(np.array([[-1, 2, 0], [1.5, -2, 0.1], [0, 0.2, -1]])).real)
    assert chain["real"] == pytest.approx(expected) and chain["imag"] == 0
    ring = refuted["ring"][2]["linearisation"]["rightmost"]
    assert ring["real"] == pytest.approx(0.5) and abs(ring["imag"]) == pytest.approx(1.5 * 3 ** 0.5)
    double = refuted["double"][2]["linearisation"]
    assert double["rightmost"]["real"] == pytest.approx(0.5)
    assert "characteristic polynomial" in double["enclosure"]["method"]


def test_the_checker_proves_a_double_eigenvalue_by_a_pair_of_discs(refuted, tmp_path):
    conclusions = "\n".join(_recheck(refuted["double"][2], tmp_path).conclusions)
    assert "Gershgorin: 2 of the 3 discs of V^-1 A V lie inside the box" in conclusions


def _q(text: str) -> Fraction:
    return Fraction(text)


def test_a_jordan_block_is_proved():
    # [[1/4, 1], [0, 1/4]]: a defective eigenvalue, whose float eigenvectors are nearly parallel
    A = {(0, 0): _q("1/4"), (0, 1): _q("1"), (1, 1): _q("1/4")}
    box = ((_q("1/5"), _q("3/10")), (_q("-1/100"), _q("1/100")))
    assert eigenvalue_in_box(A, 2, box) is not None
    assert "characteristic polynomial" in refutation._characteristic_roots(A, 2, box)
    assert eigenvalue_in_box(A, 2, ((_q("3/10"), _q("2/5")), (_q("-1/100"), _q("1/100")))) is None


@pytest.mark.parametrize("box", [((_q("1/10"), _q("1")), (_q("-1"), _q("1"))),            # right of the spectrum
                                 ((_q("-1/1000000"), _q("1/1000000")), (_q("-1"), _q("1")))])   # just beside it
def test_a_stable_matrix_has_no_eigenvalue_proved_in_a_box_without_one(box):
    # eigenvalues -10^-6 and -1 (a rotated diagonal matrix): neither box holds one
    c, s_, d1, d2 = _q("3/5"), _q("4/5"), _q("-1/1000000"), _q("-1")
    M = [[c * c * d1 + s_ * s_ * d2, c * s_ * (d1 - d2)], [c * s_ * (d1 - d2), s_ * s_ * d1 + c * c * d2]]
    if box[0][0] < 0:   # shift the box so that it holds no eigenvalue: it ends just short of -10^-6
        box = ((_q("-999999/1000000000000"), _q("1/1000000")), box[1])
    A = {(i, j): v for i, row in enumerate(M) for j, v in enumerate(row) if v != 0}
    assert eigenvalue_in_box(A, 2, box) is None


@pytest.mark.parametrize("name", list(NETWORKS))
def test_recheck_re_derives_the_refutation(refuted, name, capsys):
    _rc, out, _cert = refuted[name]
    capsys.readouterr()
    assert main(["recheck", str(out)]) == 0
    text = capsys.readouterr().out
    assert "recheck: the refutation is re-derived" in text
    assert "Re λ > 0" in text and "origin is unstable" in text


def test_a_stable_grid_is_not_refuted_early():
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.verify.stability import refute_if_unstable

    for text, expect in ((STABLE_GRID, None), (UNSTABLE_GRID, "refuted")):
        ir = load_ir_text(text)
        got = refute_if_unstable(derive(ir), [s.name for s in ir.subsystems])
        assert (got and got.result) == expect


def load_ir_text(text: str):
    import tempfile
    from pathlib import Path
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "model.net"
        path.write_text(text)
        return load_ir(path)


# ------------------------------------------------------------------ forgeries

def _grid(refuted) -> dict:
    return copy.deepcopy(refuted["grid"][2])


def _rejected(cert: dict, tmp_path, rule: str) -> str:
    report = _recheck(cert, tmp_path)
    assert not report.ok
    assert report.failure.startswith(f"refutation {rule}:"), report.failure
    return report.failure


def test_the_model_swapped_for_a_stable_one_is_rejected(refuted, tmp_path, capsys):
    cert = _grid(refuted)
    cert["model"] = load_ir_text(STABLE_GRID).to_json(with_spans=True)
    _rejected(cert, tmp_path, "linearisation")
    path = tmp_path / "certificate.json"
    path.write_text(json.dumps(cert))
    capsys.readouterr()
    assert main(["recheck", str(path)]) == 1
    assert "REJECTED at refutation linearisation: the certificate's A differs" in capsys.readouterr().out


def test_a_consistent_forgery_on_a_stable_model_is_rejected(refuted, tmp_path):
    # the model swapped and the stated A made to match it: no eigenvalue of the stable A is in the box
    cert = _grid(refuted)
    cert["model"] = load_ir_text(STABLE_GRID).to_json(with_spans=True)
    _states, A = network_linearisation(read_model(cert))
    stated = cert["linearisation"]["refutation"]["linearisation"]
    stated["entries"] = [[i, j, str(v)] for (i, j), v in sorted(A.items())]
    assert "no eigenvalue of A is proved inside" in _rejected(cert, tmp_path, "enclosure")


def test_a_coupling_coefficient_changed_is_rejected(refuted, tmp_path):
    cert = _grid(refuted)
    for c in cert["model"]["couplings"]:     # the negative line made positive: the grid is stable
        coefficient = c["expr"]["args"][0]
        if coefficient.get("num") in ("-0.5", "-1"):
            coefficient["num"] = coefficient["num"][1:]
    _states, A = network_linearisation(read_model(cert))
    dense = np.zeros((6, 6))
    for (i, j), v in A.items():
        dense[i, j] = float(v)
    assert max(np.linalg.eigvals(dense).real) < 0       # the forged network is stable
    assert "at (G1.omega, G1.delta): stated -1/5, the model gives -6/5" in _rejected(cert, tmp_path, "linearisation")


def test_a_changed_matrix_entry_is_rejected(refuted, tmp_path):
    cert = _grid(refuted)
    entries = cert["linearisation"]["refutation"]["linearisation"]["entries"]
    entries[3][2] = "1/11"
    _rejected(cert, tmp_path, "linearisation")
    cert = _grid(refuted)
    cert["linearisation"]["refutation"]["linearisation"]["states"].reverse()
    _rejected(cert, tmp_path, "linearisation")


def _box(cert) -> dict:
    return cert["linearisation"]["refutation"]["eigenvalue"]


@pytest.mark.parametrize("real, imag", [
    (["7/10", "8/10"], None),                                  # moved right, off the eigenvalue
    (["5714487608/10000000000", "5714487609/10000000000"], ["1/1000", "2/1000"]),   # moved up
    (["5714487700/10000000000", "5714487701/10000000000"], None),                   # shrunk beside it
])
def test_a_box_that_holds_no_eigenvalue_is_rejected(refuted, tmp_path, real, imag):
    cert = _grid(refuted)
    _box(cert)["real"] = real
    if imag is not None:
        _box(cert)["imag"] = imag
    _rejected(cert, tmp_path, "enclosure")


@pytest.mark.parametrize("real", [["-1/2", "-1/4"], ["0", "1"]])
def test_a_box_reaching_re_le_0_is_rejected(refuted, tmp_path, real):
    cert = _grid(refuted)
    _box(cert)["real"] = real   # ["0", "1"] does hold the eigenvalue, but not in Re > 0
    _rejected(cert, tmp_path, "half-plane")


def test_a_wide_box_around_the_eigenvalue_is_still_accepted(refuted, tmp_path):
    cert = _grid(refuted)
    _box(cert)["real"], _box(cert)["imag"] = ["1/2", "3/5"], ["-1", "1"]
    assert _recheck(cert, tmp_path).ok


@pytest.mark.parametrize("value", ["nan", "1e400", "0.5714", "inf", "1/0", 1e400, 0.5, None, "9" * 300])
def test_malformed_numbers_are_rejected(refuted, tmp_path, value):
    cert = _grid(refuted)
    _box(cert)["real"][1] = value
    _rejected(cert, tmp_path, "numbers")


def test_malformed_matrix_numbers_are_rejected(refuted, tmp_path):
    cert = _grid(refuted)
    cert["linearisation"]["refutation"]["linearisation"]["entries"][0][2] = "nan"
    _rejected(cert, tmp_path, "numbers")


@pytest.mark.parametrize("drop", [("eigenvalue",), ("eigenvalue", "imag"), ("eigenvalue", "method"),
                                  ("linearisation", "entries"), ("linearisation", "method"), ("claim",)])
def test_missing_fields_are_rejected(refuted, tmp_path, drop):
    cert = _grid(refuted)
    d = cert["linearisation"]["refutation"]
    for key in drop[:-1]:
        d = d[key]
    del d[drop[-1]]
    _rejected(cert, tmp_path, "form")


def test_a_certificate_without_a_refutation_is_rejected(refuted, tmp_path):
    cert = _grid(refuted)
    del cert["linearisation"]
    _rejected(cert, tmp_path, "form")


def test_a_non_smooth_model_is_not_re_derived(refuted, tmp_path):
    # abs is not differentiable at 0: Lyapunov's indirect method does not apply
    cert = _grid(refuted)
    coupling = next(c for c in cert["model"]["couplings"] if c["target"] == "G1" and c["source"] == "G3")
    coupling["expr"]["args"][1]["call"] = "abs"
    assert "Abs" in _rejected(cert, tmp_path, "smooth")


def test_an_origin_that_is_no_equilibrium_is_rejected(refuted, tmp_path):
    cert = _grid(refuted)
    coupling = next(c for c in cert["model"]["couplings"] if c["target"] == "G1" and c["source"] == "G3")
    coupling["expr"]["args"][1]["call"] = "cos"
    _rejected(cert, tmp_path, "equilibrium")


_U = sp.Symbol("u", real=True)


@pytest.mark.parametrize("expr, smooth", [
    (sp.sqrt(1 + _U ** 2) + sp.log(2 + _U) + 1 / (1 + _U) + sp.tan(_U + 1) + sp.Abs(1 + _U), True),
    (sp.sin(_U) * sp.exp(_U) + sp.tanh(_U) + sp.atan(_U ** 3) + sp.cos(_U) ** 2, True),
    (sp.sqrt(_U ** 2), False), (sp.Abs(_U), False), (sp.log(1 + _U) + sp.log(_U), False), (1 / _U, False),
    (_U ** sp.Rational(3, 2), False), (sp.tan(_U + sp.pi / 2), False), (sp.log(_U - 1), False)])
def test_the_checkers_smoothness_rule(expr, smooth):
    assert (refutation._not_smooth(expr, {_U: sp.Integer(0)}) is None) is smooth
