"""cvnlc simulate OUT: trajectories from inside and outside the certified set."""
from __future__ import annotations

import json
from pathlib import Path

from cvnl_lang.diagnostics import Diagnostic, ModelError


def add_arguments(p):
    p.add_argument("out", help="a verification output directory (with certificate.json) or the file itself")
    p.add_argument("-n", "--samples", type=int, default=1000, help="trajectories from inside (and outside)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-T", "--horizon", type=float, default=40.0, help="integration horizon")


def run(args) -> int:
    from cvnl_lang.verify.simulate import simulate_certificate
    path = Path(args.out)
    path = path / "certificate.json" if path.is_dir() else path
    try:
        cert = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ModelError([Diagnostic("E401", f"cannot read a certificate at {path}: {e}")]) from None
    if cert.get("result") != "certified":
        print(f"the certificate's result is {cert.get('result')!r}: nothing certified to simulate")
        return 2
    from cvnl_lang.verify.simulate import EmptyRegion
    try:
        r = simulate_certificate(cert, args.samples, args.samples, args.seed, args.horizon)
    except EmptyRegion as e:
        print(f"nothing to simulate: {e}")
        return 2
    except (KeyError, TypeError, ValueError, ArithmeticError) as e:
        raise ModelError([Diagnostic("E401", f"the certificate at {path} cannot be simulated: "
                                             f"{type(e).__name__}: {e}")]) from None
    if r.get("form") == "network":
        print("network form: the certified set is R = {x in D : V(x) <= c}, one set in the whole network's space")
    print(f"inside the certified set: {r['inside_converged']}/{r['inside']} trajectories converged")
    if r.get("note"):
        print(f"note: {r['note']}")
    print(f"just outside it ({r['outside_rule']}): {r['outside_converged']}/{r['outside']} converged "
          f"(the certificate is conservative where these converge)")
    print(json.dumps(r))
    return 0 if r["inside_converged"] == r["inside"] else 1
