"""Step 1 failed: refute a provably unstable linearisation, otherwise explain what was not certified."""
import json
import time
from fractions import Fraction
from types import SimpleNamespace

import flint
import numpy as np
import pytest
import sympy as sp

from cvnl_lang.cli import main
from cvnl_lang.verify.stability import diagnose
from cvnl_lang.verify.stability.diagnose import NOT_STABLE, diagnose_local_failure
from cvnl_lang.verify.stability import refute_if_unstable
from cvnl_lang.verify.stability.enclose import enclose_eigenvalue
from cvnl_lang.verify.stability.linearise import network_jacobian
from cvnl_lang.verify.stability.record import arb_interval, stated_box
from cvnl_lang.verify.stability.smooth import not_smooth_at_origin

PAIR = """network pair {{
  subsystem A {{
    state z in [-1, 1]
    der z = -z - z^3
  }}
  subsystem B {{
    state z in [-1, 1]
    der z = -z - z^3
  }}
  coupling A <- B: der z += {k} * B.z
  coupling B <- A: der z += {k_back} * A.z
  lyapunov quadratic {{ Q = identity }}
  verify {{ steps = [local, reach(quadratic)]{options} }}
}}
"""

# A alone is a damped oscillator; the coupling from B adds 1.5 A.y to A's own damping term, so the
# network's unstable mode (0.25 ± 0.968i) lives in A only, while B and C are weakly coupled and stable
ONE_SUBSYSTEM_MODE = """network onesub {
  subsystem A {
    state x in [-2, 2]
    state y in [-2, 2]
    der x = y
    der y = -x - y
  }
  subsystem B {
    state z in [-1, 1]
    der z = -z - z^3
  }
  subsystem C {
    state w in [-1, 1]
    der w = -w
  }
  coupling A <- B: der y += 1.5 * (A.y * (1 + B.z^2))
  coupling B <- C: der z += 0.1 * C.w
  coupling C <- B: der w += 0.1 * B.z
  lyapunov quadratic { Q = identity }
  verify { steps = [local, reach(quadratic)] }
}
"""

NOT_HURWITZ = """network bad {
  subsystem A {
    state z in [-1, 1]
    der z = z - z^3
  }
  subsystem B {
    state z in [-1, 1]
    der z = -z - z^3
  }
  coupling A <- B: der z += 0.1 * B.z
  lyapunov quadratic { Q = identity }
  verify { steps = [local, reach(quadratic)] }
}
"""


def _verify(tmp_path, text: str, name: str = "model"):
    model = tmp_path / f"{name}.net"
    model.write_text(text)
    out = tmp_path / f"{name}_out"
    rc = main(["verify", str(model), "-o", str(out), "--no-plots", "--jobs", "1"])
    cert = json.loads((out / "certificate.json").read_text()) if (out / "certificate.json").exists() else None
    return rc, cert, out


@pytest.mark.parametrize("k, eigenvalue", [("1.5", 0.5), pytest.param("1.05", 0.05, marks=pytest.mark.slow)])
def test_symmetric_coupling_past_the_decay_is_refuted(tmp_path, k, eigenvalue):
    rc, cert, out = _verify(tmp_path, PAIR.format(k=k, k_back=k, options=""))
    assert rc == 1
    assert cert["result"] == "refuted"
    lin = cert["linearisation"]
    assert lin["proved_unstable"] is True
    assert lin["stage"] == "before the steps" and cert["steps"] == []   # refuted ahead of Step 0 and 1
    assert lin["rightmost"]["real"] == pytest.approx(eigenvalue, abs=1e-12)
    assert set(lin["mode"]) == {"A", "B"}   # the mode (1, 1) is shared equally
    refutation = next(n for n in cert["notes"] if n.startswith("refuted:"))
    assert f"λ ≈ {eigenvalue:.6g}" in refutation and NOT_STABLE in refutation
    assert "**Result: refuted**" in (out / "report.md").read_text()


def test_weak_symmetric_coupling_is_certified(tmp_path):
    rc, cert, _out = _verify(tmp_path, PAIR.format(k="0.5", k_back="0.5", options=""))
    assert rc == 0
    assert cert["result"] == "certified"
    assert "linearisation" not in cert


@pytest.mark.slow
def test_a_mode_in_one_subsystem_names_that_subsystem(tmp_path):
    rc, cert, _out = _verify(tmp_path, ONE_SUBSYSTEM_MODE)
    assert rc == 1
    lin = cert["linearisation"]
    assert list(lin["mode"]) == ["A"] and lin["mode"]["A"] == pytest.approx(1.0)
    assert lin["rightmost"]["real"] == pytest.approx(0.25) and lin["rightmost"]["imag"] == pytest.approx(15 ** 0.5 / 4)
    assert "complex" in lin["enclosure"]["method"]


def test_an_unstable_subsystem_is_rejected_by_the_compiler(tmp_path, capsys):
    rc, cert, _out = _verify(tmp_path, NOT_HURWITZ)
    assert rc == 3
    assert cert is None
    captured = capsys.readouterr()
    assert "E250" in captured.out + captured.err


def test_stable_linearisation_explains_the_failing_rows(tmp_path):
    # A <- B (2) against B <- A (0.1): eigenvalues -1 ± 0.447, but the paper's gain bound puts the
    # coupling into A's diagonal entry of Λ, which becomes positive
    rc, cert, _out = _verify(tmp_path, PAIR.format(k="2", k_back="0.1", options="\n    local_gains = paper"))
    assert rc == 2
    assert cert["result"] == "unknown"
    notes = "\n".join(cert["notes"])
    assert "the linearised network is stable (rightmost eigenvalue ≈ -0.552786" in notes
    assert "rows of Λ that fail (paper gain bounds): A (Λ_ii >= 0" in notes
    assert "local_gains" in notes    # what to try instead (checked by run/guidance.py)
    assert cert["linearisation"]["proved_unstable"] is False


# ------------------------------------------------------------------ the proof on its own

def _rotated(d1: Fraction, d2: Fraction):
    """Q diag(d1, d2) Q^T with the exact rotation Q = [[3/5, -4/5], [4/5, 3/5]]."""
    c, s = Fraction(3, 5), Fraction(4, 5)
    return [[c * c * d1 + s * s * d2, c * s * (d1 - d2)], [c * s * (d1 - d2), s * s * d1 + c * c * d2]]


def _entries(M):
    return {(i, j): v for i, row in enumerate(M) for j, v in enumerate(row) if v != 0}


def test_an_eigenvalue_just_above_zero_is_proved_or_left_unknown():
    M = _rotated(Fraction(1, 10 ** 9), Fraction(-1))
    values, vectors = np.linalg.eig(np.array(M, dtype=float))
    best = int(np.argmax(values.real))
    enclosure, _why = enclose_eigenvalue(_entries(M), 2, values[best], vectors[:, best])
    if enclosure is not None:   # proved: the enclosure holds 1e-9 and lies right of 0
        assert enclosure.proves_unstable
        assert enclosure.real.contains(flint.arb(flint.fmpq(1, 10 ** 9)))


@pytest.mark.parametrize("guess", [-1e-9, 1e-9, 1e-6])
def test_a_stable_matrix_is_never_proved_unstable(guess):
    # the true eigenvalue -1e-9 is simple and well separated: whatever the float guess says,
    # an enclosure can only hold an eigenvalue, never the claim Re λ > 0
    M = _rotated(Fraction(-1, 10 ** 9), Fraction(-1))
    _values, vectors = np.linalg.eig(np.array(M, dtype=float))
    for vector in (vectors[:, 0], vectors[:, 1], np.array([1.0, 0.3])):
        enclosure, _why = enclose_eigenvalue(_entries(M), 2, complex(guess), vector)
        assert enclosure is None or not enclosure.proves_unstable


def test_a_double_eigenvalue_is_proved_by_the_characteristic_polynomial():
    J = [[Fraction(1, 4), Fraction(1)], [Fraction(0), Fraction(1, 4)]]   # a Jordan block
    enclosure, _why = enclose_eigenvalue(_entries(J), 2, 0.25 + 0j, np.array([1.0, 0.0]))
    assert enclosure is not None and enclosure.proves_unstable
    assert "characteristic polynomial" in enclosure.method   # Krawczyk needs a simple eigenvalue


def test_a_float_eigenvalue_alone_refutes_nothing(monkeypatch):
    der = _ring_derivation(4, Fraction(6, 10))
    monkeypatch.setattr(diagnose, "enclose_eigenvalue", lambda *a: (None, "no proof in this test"))
    result = diagnose_local_failure(der, list(der.subsystems), None)
    assert result.result == "unknown"
    assert "looks unstable: rightmost eigenvalue ≈ 0.17082 (floating point" in result.notes[0]
    assert "not proved: no proof in this test" in result.notes[0]


def test_lambda_rows_without_a_positive_diagonal_use_p_equal_c():
    detail = {"last_lambda": [[Fraction(-1), Fraction(3)], [Fraction(1, 2), Fraction(-1)]],
              "last_c": {"A": Fraction(1), "B": Fraction(1)}, "last_names": ["A", "B"]}
    notes = diagnose._lambda_notes(detail, ["A", "B"])
    assert notes[0] == "rows of Λ that fail: A ((Λc)_i >= 0 at p = c, the largest p allowed)"
    assert "Λ's rightmost eigenvalue ≈ 0.2247 >= 0" in notes[1]
    assert diagnose._lambda_notes({}, ["A", "B"]) == []   # an engine that records no Λ


# ------------------------------------------------------------------ a 600-state network

def _ring_derivation(count: int, gain: Fraction):
    """``count`` damped oscillators x' = y, y' = -x - y on a ring, y_i += gain (x_{i-1} + x_{i+1}).

    A_net = I ⊗ A + L ⊗ B: the ring's largest adjacency eigenvalue 2 gives s^2 + s + 1 - 2 gain = 0,
    so for gain 0.6 the rightmost eigenvalue is (-1 + sqrt(1.8)) / 2 ≈ 0.1708, real and simple."""
    subsystems, couplings = {}, {}
    A = sp.Matrix([[0, 1], [-1, -1]])
    symbols = {i: list(sp.symbols(f"S{i}.x S{i}.y")) for i in range(count)}
    for i in range(count):
        subsystems[f"S{i}"] = SimpleNamespace(symbols=symbols[i], A=A, f=A * sp.Matrix(symbols[i]))
    for i in range(count):
        for j in ((i - 1) % count, (i + 1) % count):
            xt, xs = symbols[i], symbols[j]
            G = sp.Matrix([0, sp.Rational(gain.numerator, gain.denominator) * xs[0]])
            couplings[(f"S{i}", f"S{j}")] = SimpleNamespace(G=G, DG=G.jacobian(xt + xs), variables=xt + xs)
    return SimpleNamespace(subsystems=subsystems, couplings=couplings)


def test_network_jacobian_of_the_ring_is_exact():
    der = _ring_derivation(3, Fraction(6, 10))
    jac = network_jacobian(der, list(der.subsystems))
    assert jac.exact and jac.size == 6
    dense = jac.matrix.toarray()
    assert dense[1, 0] == -1 and dense[1, 2] == 0.6 and dense[1, 4] == 0.6 and dense[0, 2] == 0
    assert jac.entries[(1, 2)] == Fraction(3, 5)


def test_a_refutation_after_step_1_states_what_recheck_re_derives():
    der = _ring_derivation(4, Fraction(6, 10))
    result = diagnose_local_failure(der, list(der.subsystems), None)
    assert result.result == "refuted"
    record = result.data["refutation"]
    assert record["linearisation"]["states"][:3] == ["S0.x", "S0.y", "S1.x"]
    jac = network_jacobian(der, list(der.subsystems))
    assert {(i, j): Fraction(v) for i, j, v in record["linearisation"]["entries"]} == jac.entries
    (re_lo, re_hi), (im_lo, im_hi) = ([Fraction(v) for v in record["eigenvalue"][k]] for k in ("real", "imag"))
    assert 0 < re_lo < (-1 + 1.8 ** 0.5) / 2 < re_hi and im_lo < 0 < im_hi


@pytest.mark.slow
def test_a_600_state_ring_is_refuted_in_seconds():
    der = _ring_derivation(300, Fraction(6, 10))
    t0 = time.perf_counter()
    result = diagnose_local_failure(der, list(der.subsystems), None)
    wall = time.perf_counter() - t0
    assert result.result == "refuted", result.notes
    assert result.data["states"] == 600
    assert result.data["rightmost"]["real"] == pytest.approx((-1 + 1.8 ** 0.5) / 2, abs=1e-9)
    assert len(result.data["mode"]) == 3   # spread evenly over the ring: the top few are named
    assert wall < 30, f"the diagnosis took {wall:.1f} s"


# ------------------------------------------------------------------ smoothness and the stated box

def test_a_non_smooth_network_is_never_refuted(tmp_path):
    # abs(A.z) has no derivative at 0 (sympy's sign(0) = 0 would give the unstable [[-1, 1.5], [1.5, -1]]):
    # Lyapunov's indirect method does not apply, so nothing is refuted on the linearisation
    from cvnl_lang.compiler.load import load_ir
    from cvnl_lang.compiler.passes.derive import derive
    model = tmp_path / "rough.net"
    model.write_text(PAIR.format(k="1.5", k_back="1.5", options="").replace(
        "der z += 1.5 * A.z", "der z += 1.5 * A.z + 0.5 * abs(A.z)"))
    ir = load_ir(model)
    der = derive(ir)
    names = [s.name for s in ir.subsystems]
    assert refute_if_unstable(der, names) is None
    result = diagnose_local_failure(der, names, None)
    assert result.result == "unknown"
    assert "not smooth near the origin" in result.notes[0] and "refutation" not in result.data


_X = sp.Symbol("x", real=True)


@pytest.mark.parametrize("expr, smooth", [
    (sp.sqrt(1 + _X ** 2) + sp.log(2 + _X) + 1 / (1 + _X) + sp.tan(_X + 1) + sp.Abs(1 + _X), True),
    (sp.sin(_X) * sp.exp(_X) + sp.tanh(_X) + sp.atan(_X ** 3) + sp.cos(_X) ** 2, True),
    (sp.sqrt(_X ** 2), False), (sp.Abs(_X), False), (sp.log(1 + _X) + sp.log(_X), False), (1 / _X, False),
    (_X ** sp.Rational(3, 2), False), (sp.tan(_X + sp.pi / 2), False)])
def test_smoothness_at_the_origin(expr, smooth):
    assert (not_smooth_at_origin([expr], [_X]) is None) is smooth


def test_the_stated_box_holds_the_enclosure_and_stays_right_of_zero():
    for mid, rad in ((Fraction(4, 7), Fraction(1, 10 ** 15)), (Fraction(1, 10 ** 9), Fraction(1, 10 ** 12))):
        ball = flint.arb(flint.fmpq(mid.numerator, mid.denominator), flint.fmpq(rad.numerator, rad.denominator))
        lo, hi = arb_interval(ball)
        assert lo <= mid - rad and mid + rad <= hi
        (re_lo, re_hi), (im_lo, im_hi) = stated_box((lo, hi), (Fraction(0), Fraction(0)))
        assert 0 < re_lo <= lo and hi <= re_hi and im_lo < 0 < im_hi
        assert re_hi - re_lo < Fraction(1, 10 ** 5)
