"""The network certificate (issue 27): V = Σ S_i + Σ U_e from the couplings' shared potentials.

A lossless three-machine grid whose lines are half as strong as the machines' own ties fails the
paper's Step 1 in both gain forms and is certified by the network form; the certificate
re-checks, 1000 simulated trajectories from its set converge, and tampered certificates are
rejected. A non-power network (a ring of Duffing oscillators with springs as strong as their own
stiffness) is certified the same way.
"""
from __future__ import annotations

import copy
import json
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.verify.check import check_certificate

from network_models import STRONG3  # noqa: E402

# x'' = -a x - b x^3 - c x' + k (x_prev - x) + k (x_next - x): springs (0.5 each, two per node) as
# strong as the oscillators' own stiffness a; written with inline equations (no template needed)
DUFFING4 = """
network duffing4 {
  param a = [1, 0.9, 1.1, 0.8]
  param b = [0.2, 0.1, 0.3, 0.2]
  param c = [0.6, 0.5, 0.7, 0.4]
  for i in 1..4 {
    subsystem D[i] {
      state x in [-2, 2]
      state v in [-3, 3]
      der x = v
      der v = -a[i] * x - b[i] * x^3 - c[i] * v
    }
  }
  for (i, j) in [[1, 2], [2, 3], [3, 4], [4, 1]] {
    coupling D[i] <- D[j]: der v += 0.5 * (source.x - target.x)
    coupling D[j] <- D[i]: der v += 0.5 * (source.x - target.x)
  }
  lyapunov quadratic { Q = identity }
  verify { steps = [local, reach(quadratic)] }
}
"""


def _verify(tmp_path, text: str, name: str):
    from cvnl_lang.verify.run.job import verify_model
    model = tmp_path / f"{name}.net"
    model.write_text(text)
    out = tmp_path / f"out_{name}"
    class Quiet:
        def print(self, *a, **k):
            pass
    run = verify_model(model, out, plots=False, estimates=False, console=Quiet())
    cert = json.loads((out / "certificate.json").read_text())
    return run, cert, out


@pytest.fixture
def strong3(strong3_run):
    cert, _, out = strong3_run
    return None, cert, out


def test_energy_structure_is_found_from_the_couplings():
    """Fast: the shared potential of a sine line and its weights, and that V' splits exactly."""
    from cvnl_lang.compiler.passes import energy
    qa, va, qb, vb, z = sp.symbols("A.q A.v B.q B.v z", real=True)
    ma, mb, K = sp.Rational(2), sp.Rational(3, 2), sp.Rational(1, 2)
    edge = energy.edge_potential("A", "B", K / ma * sp.sin(qb - qa), K / mb * sp.sin(qa - qb), qa, qb)
    assert edge.ratio == mb / ma                       # μ_B / μ_A: the machines' inertias
    assert sp.simplify(sp.diff(edge.potential, qa) + K / ma * sp.sin(qb - qa)) == 0
    assert energy.reduced(edge.potential, qa, qb, z) is not None
    with pytest.raises(energy.NotApplicable):          # a one-sided (non-mirrored) pair has no potential
        energy.edge_potential("A", "B", K * sp.sin(qb - qa), K * qb, qa, qb)


@pytest.mark.slow   # the shared run takes about 8 s
def test_paper_form_fails_and_the_network_form_certifies(strong3):
    run, cert, out = strong3
    local = [s for s in cert["steps"] if s["name"] == "local"]
    assert local and not local[0]["ok"]                   # the paper's Step 1, both gain forms
    assert cert["result"] == "certified" and cert["form"] == "network"
    level = Fraction(cert["network_certificate"]["level"])
    assert level > 0
    report = check_certificate(cert, str(out))
    assert report.ok, report.failure


@pytest.mark.slow   # the shared run takes about 8 s
def test_trajectories_from_the_network_set_converge(strong3):
    """1000 starts drawn from R = {x in D : V <= c}, integrated in the whole network, converge;
    an independent check of the claim (plain simulation, not the certificate's arithmetic)."""
    from cvnl_lang.compiler.ir import SystemIR
    from cvnl_lang.report.network_sets import network_set
    from cvnl_lang.verify.simulate import integrate, network_field
    _, cert, _ = strong3
    ns = network_set(cert)
    X0 = ns.sample(1000, np.random.default_rng(0), inside=True)
    assert X0.shape[0] == 1000 and np.all(ns.contains(X0))
    ir = SystemIR.from_json(cert["model"])
    _, field = network_field(ir)
    converged, _ = integrate(field, X0, T=60.0)
    assert converged.all(), f"{(~converged).sum()} of 1000 did not converge"
    outside = ns.sample(200, np.random.default_rng(1), inside=False)   # the test can fail: V > c there
    assert not np.any(ns.contains(outside))


@pytest.mark.slow   # the shared run takes about 8 s
def test_v_decreases_along_the_whole_network_at_sampled_points(strong3):
    """V' of the whole network (not its node/edge split) is negative at 20000 points of R's box:
    a cross-check of the split the certificate rests on, by plain evaluation."""
    from cvnl_lang.compiler.ir import SystemIR
    from cvnl_lang.report.network_sets import network_set
    from cvnl_lang.verify.simulate import network_field
    _, cert, _ = strong3
    ns = network_set(cert)
    _, field = network_field(SystemIR.from_json(cert["model"]))
    rng = np.random.default_rng(2)
    lo = np.concatenate([ns.box[n][:, 0] for n in ns.names])
    hi = np.concatenate([ns.box[n][:, 1] for n in ns.names])
    X = lo + (hi - lo) * rng.random((20000, lo.size))
    h = 1e-6
    F = field(X)
    dV = (ns.value(X + h * F) - ns.value(X - h * F)) / (2 * h)
    assert np.all(dV < 1e-9), float(dV.max())


def _rejected(cert, out, *words):
    report = check_certificate(cert, str(out), leaves=False)
    assert not report.ok
    assert all(w in report.failure for w in words), report.failure
    print(report.failure)
    return report.failure


@pytest.mark.slow   # the shared run takes about 8 s
def test_tampered_network_certificates_are_rejected(strong3):
    _, cert, out = strong3
    nc = "network_certificate"

    forged = copy.deepcopy(cert)                           # a level above the faces' minimum
    forged[nc]["level"] = str(Fraction(forged[nc]["face_minima"]["G2"]) * 2)
    _rejected(forged, out, "network level")

    forged = copy.deepcopy(cert)                           # a larger box than the one proved (the domain
    forged["model"]["subsystems"][0]["states"][0]["lo"] = "-3"   # widened too, so only the proofs object)
    forged["model"]["subsystems"][0]["states"][0]["hi"] = "3"
    forged[nc]["boxes"]["G1"]["delta"] = ["-3", "3"]
    _rejected(forged, out, "does not contain")

    forged = copy.deepcopy(cert)                           # an edge dropped: its couplings are unaccounted
    forged[nc]["edges"] = forged[nc]["edges"][1:]
    _rejected(forged, out, "belongs to no edge")

    forged = copy.deepcopy(cert)                           # another storage for G1 (weights forged)
    forged[nc]["storages"]["G1"] = forged[nc]["storages"]["G2"]
    _rejected(forged, out)                                 # wrong symbols: G1's storage reads G2's states

    forged = copy.deepcopy(cert)                           # the weights forged by scaling one storage
    root = forged[nc]["storages"]["G1"]
    root["nodes"].append(["num", "2/1"])
    root["nodes"].append(["mul", root["root"], len(root["nodes"]) - 1])
    root["root"] = len(root["nodes"]) - 1
    _rejected(forged, out, "network")                      # (its edges' terms no longer cancel)

    forged = copy.deepcopy(cert)                           # a stronger line: the model is another network
    for c in forged["model"]["couplings"]:
        c["expr"] = {"op": "*", "args": [{"num": "10"}, c["expr"]]}
    _rejected(forged, out, "network")                      # (the edges' terms no longer cancel)

    forged = copy.deepcopy(cert)                           # another damping: the node pieces are other claims
    eq = forged["model"]["subsystems"][0]["equations"]["omega"]
    forged["model"]["subsystems"][0]["equations"]["omega"] = {"op": "*", "args": [{"num": "1/2"}, eq]}
    _rejected(forged, out, "no answer")

    forged = copy.deepcopy(cert)                           # no strictness: V' < 0 off 0 would not follow
    forged[nc]["strictness"] = "0"
    _rejected(forged, out, "strictness")

    forged = copy.deepcopy(cert)                           # an answer that did not prove its piece
    for e in forged["obligations"]:
        if e["id"] == "network.decrease.G1.band":
            e["answer"] = "UNKNOWN"
    _rejected(forged, out, "network.decrease.G1")


@pytest.mark.slow
def test_diffusive_oscillators_are_certified_the_same_way(tmp_path):
    """Non-power, quartic potentials, linear springs: Step 1 fails, the network form certifies,
    and the certificate re-checks."""
    run, cert, out = _verify(tmp_path, DUFFING4, "duffing4")
    assert not [s for s in cert["steps"] if s["name"] == "local"][0]["ok"]
    assert cert["result"] == "certified" and cert["form"] == "network"
    report = check_certificate(cert, str(out))
    assert report.ok, report.failure


@pytest.mark.slow
@pytest.mark.parametrize("form, result", [("network", "certified"), ("paper", "unknown")])
def test_the_verify_block_chooses_the_form(tmp_path, form, result):
    text = STRONG3.replace("level_search = uniform", f"level_search = uniform\n    certificate = {form}")
    run, cert, _ = _verify(tmp_path, text, f"strong3_{form}")
    assert cert["result"] == result
    assert (cert.get("form") == "network") == (form == "network")
    if form == "network":     # asked for: Step 1 is not run at all
        assert not [s for s in cert["steps"] if s["name"] == "local"]


def test_a_one_way_coupling_says_why_the_network_form_does_not_apply(tmp_path):
    """A coupling without its mirror has no shared potential: the form asked for is unknown, and
    the reason names the coupling (not a setting that could not help)."""
    text = DUFFING4.replace("coupling D[j] <- D[i]: der v += 0.5 * (source.x - target.x)", "") \
                   .replace("verify { steps", "verify { certificate = network; steps")
    run, cert, _ = _verify(tmp_path, text, "oneway")
    assert cert["result"] == "unknown"
    assert "no mirror coupling" in cert["reason"] and "D1" in cert["reason"]
