"""The strong three-machine grid of the network-certificate tests, with a fault at G1's terminal, and
one verification of it (both CCT arguments: `cct_bound = both`) that tests/test_network_certificate.py
and tests/test_cct_bounds.py share
(conftest.py's session fixture ``strong3_run``): the network form, its CCT bound, one run."""
from __future__ import annotations

import json

STRONG3 = """
import power
import couplings

network strong3 {
  param m = [2, 1.5, 1]
  param d = [0.8, 0.6, 0.5]
  param k = [1, 0.95, 1.05]
  param K = [[0, 0.5, 0.4], [0.5, 0, 0.6], [0.4, 0.6, 0]]

  for i in 1..3: subsystem G[i] = SwingMachine(m = m[i], d = d[i], k = k[i])
  for (i, j) in nonzeros(K) {
    coupling G[i] <- G[j] = Sinusoidal(k = K[i][j] / m[i], into = omega, angle = delta)
  }

  lyapunov quadratic { Q = identity }
  verify {
    solver = builtin
    steps = [local, reach(quadratic)]
    level_search = uniform
  }
}
"""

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
                                     'level_search = uniform\n    faults = "strong3_fault_g1.net"\n'
                                     '    cct_bound = both'))
    return model



def verify_strong3(tmp_path):
    """(certificate, report, output directory) of `cvnlc verify` on the faulted strong3 model."""
    from cvnl_lang.cli import main
    model = _write(tmp_path)
    out = tmp_path / "out"
    assert main(["verify", str(model), "-o", str(out), "--no-estimates", "--no-plots"]) == 0
    return json.loads((out / "certificate.json").read_text()), json.loads((out / "report.json").read_text()), out


def certified_V(cert):
    """(states, V, post-fault IR, its field) of a network certificate: V = Σ S_i + Σ U_e as the
    certificate states them, in the model's state symbols (for independent sampling checks)."""
    from cvnl_lang.compiler.ir import SystemIR
    from cvnl_lang.verify.arb.serialize import expr_from_json
    from cvnl_lang.verify.simulate import network_field
    nc = cert["network_certificate"]
    post = SystemIR.from_json(cert["model"])
    syms, field = network_field(post)
    names = [str(s) for s in syms]
    V = sum(expr_from_json(nc["storages"][n], variables=names, arities={}) for n in nc["storages"])
    V += sum(expr_from_json(e["storage"], variables=names, arities={}) for e in nc["edges"])
    return syms, V, post, field
