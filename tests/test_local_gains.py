"""Step 1 beyond the paper's gain bounds: the P-weighted form, and P chosen for the network.

Networks outside the paper's example: two scalar cubic decays coupled both ways (stable for k < 1;
the paper's bounds certify k < 2/3 only), and a ring of four lightly damped pendulums.
"""
import json
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.cli import main
from cvnl_lang.verify.check import check_run

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

TWO_SCALAR = """network twoscalar {{
  subsystem A {{
    state z in [-2, 2]
    der z = -z - z^3
  }}
  subsystem B {{
    state z in [-2, 2]
    der z = -z - z^3
  }}
  coupling A <- B: der z += {k} * B.z
  coupling B <- A: der z += {k} * A.z
  lyapunov quadratic {{ Q = identity }}
  verify {{ {gains}steps = [local, reach(quadratic)] }}
}}
"""


def _run(tmp_path, text: str, name: str = "m") -> tuple[int, dict]:
    model = tmp_path / f"{name}.net"
    model.write_text(text)
    out = tmp_path / f"{name}_out"
    rc = main(["verify", str(model), "-o", str(out), "--no-plots", "--jobs", "1"])
    return rc, json.loads((out / "certificate.json").read_text()), out


def _local(cert):
    return next(s for s in cert["steps"] if s["name"] == "local")


@pytest.mark.slow
def test_weighted_gains_certify_close_to_the_stability_limit(tmp_path):
    rc, cert, out = _run(tmp_path, TWO_SCALAR.format(k="0.95", gains=""))
    assert rc == 0 and cert["result"] == "certified"
    loc = _local(cert)
    assert loc["gain_form"] == "weighted" and loc["forms_tried"]["weighted"] is True
    assert check_run(str(out), jobs=1).ok


def test_the_paper_form_stops_at_two_thirds(tmp_path):
    rc, cert, _ = _run(tmp_path, TWO_SCALAR.format(k="0.95", gains="local_gains = paper; "), "paper95")
    assert rc == 2 and cert["result"] == "unknown"
    rc, cert, out = _run(tmp_path, TWO_SCALAR.format(k="0.6", gains="local_gains = paper; "), "paper60")
    assert rc == 0 and _local(cert)["gain_form"] == "paper"
    assert check_run(str(out), jobs=1).ok


@pytest.mark.slow
def test_the_weighted_form_is_sound_on_its_own(tmp_path):
    """k = 0.99: still stable, and every weighted gain is a certified sup (the checker re-derives them)."""
    rc, cert, out = _run(tmp_path, TWO_SCALAR.format(k="0.99", gains="local_gains = weighted; "), "w99")
    assert rc == 0
    loc = _local(cert)
    mu = Fraction(loc["decay"]["A"])
    assert Fraction(3, 2) < mu <= 2          # lambda_min(P^-1 Q) = 2 for P = 1/2, Q = 1
    lam = [[Fraction(v) for v in row] for row in loc["Lambda"]]
    assert lam[0][1] >= Fraction(99, 100)     # b = k exactly for equal P
    assert check_run(str(out), jobs=1).ok


def test_network_choice_of_P_solves_the_shifted_lyapunov_equation():
    from cvnl_lang.compiler.passes.network_p import choose_fraction
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.semantics import load_model
    ir = load_model(str(EXAMPLES / "pendulum/pendulum4.net"))
    der = derive(ir)
    for n, d in der.subsystems.items():
        assert "chosen for the network" in d.choice
        assert d.A.T * d.P + d.P * d.A + d.Q == sp.zeros(2, 2)           # exact
        assert np.all(np.linalg.eigvalsh(np.array(d.Q.tolist(), dtype=float)) > 0)
    A = {n: d.A for n, d in der.subsystems.items()}
    DG0 = {p: np.array(cd.DG.subs({v: 0 for v in cd.variables}).tolist(), dtype=float)
           for p, cd in der.couplings.items()}
    best, scores = choose_fraction(A, DG0, {n: 2 for n in A})
    assert best > 0 and scores[best] < scores[0.0] and scores[best] < 0   # a margin Q = I does not give


@pytest.mark.slow
def test_pendulum_ring_is_certified_only_with_the_new_step1(tmp_path):
    text = (EXAMPLES / "pendulum/pendulum4.net").read_text()
    quadratic_only = text.replace(", reach(neural)]", "]")
    rc, cert, out = _run(tmp_path, quadratic_only, "p4")
    assert rc == 0 and cert["result"] == "certified"
    assert _local(cert)["gain_form"] == "weighted"
    assert all("chosen for the network" in c["P_choice"] for c in cert["candidates"]["quadratic"].values())
    assert check_run(str(out), jobs=1).ok
    with_identity = quadratic_only.replace("lyapunov quadratic { }", "lyapunov quadratic { Q = identity }")
    rc, cert_identity, _ = _run(tmp_path, with_identity, "p4_identity")
    assert rc == 0 and _local(cert_identity)["gain_form"] == "weighted"
    # the network's choice of P certifies a larger region than Q = I
    assert sum(r["area"] for r in cert["region"].values()) > 1.5 * sum(r["area"] for r in cert_identity["region"].values())
    paper_gains = with_identity.replace("verify { steps", "verify { local_gains = paper; certificate = paper; steps")
    rc, _cert, _ = _run(tmp_path, paper_gains, "p4_paper")
    assert rc == 2   # what cvnl certified before: nothing
    # with the paper's gains alone Step 1 fails, and the network form (the default's fallback) certifies it
    rc, cert_network, _ = _run(tmp_path, paper_gains.replace("certificate = paper; ", ""), "p4_network")
    assert rc == 0 and cert_network.get("form") == "network"


@pytest.mark.slow
def test_paper_form_reproduces_the_papers_step1_on_vdp10(tmp_path):
    text = (EXAMPLES / "vdp10/vdp10_d3.net").read_text()
    model = text.replace("import oscillators", f"import oscillators").replace(
        "steps = [local, reach(quadratic), reach(neural)]", "local_gains = paper; steps = [local]")
    assert "local_gains = paper" in model
    (tmp_path / "vdp.net").write_text(model)
    rc = main(["verify", str(tmp_path / "vdp.net"), "-o", str(tmp_path / "out"), "--no-plots"])
    cert = json.loads((tmp_path / "out" / "certificate.json").read_text())
    loc = _local(cert)
    assert loc["gain_form"] == "paper"
    assert Fraction(loc["scale"]) == Fraction(3, 32)   # 0.094 (the paper: 0.086)
