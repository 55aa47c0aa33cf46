"""`cvnlc check FILE [--json]`: parse and check a model; exit 0 when valid, 3 with diagnostics."""
from __future__ import annotations

import json
import sys

HELP = "check a .net model and report diagnostics"


def add_arguments(parser) -> None:
    parser.add_argument("file", help="the .net model")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object (model summary and diagnostics), also on error")


def summary(system, diagnostics) -> dict:
    """The `check --json` object: network, subsystems, couplings, lyapunov, steps, diagnostics."""
    out = {"network": None, "subsystems": [], "couplings": [], "lyapunov": [], "steps": [],
           "diagnostics": [d.to_json() for d in diagnostics]}
    if system is None:
        return out
    out["network"] = system.network
    out["subsystems"] = [{"name": s.name, "template": s.template,
                          "states": [{"name": st.name, "lo": st.lo, "hi": st.hi} for st in s.states],
                          "params": s.params} for s in system.subsystems]
    pairs: dict[tuple[str, str], list[str]] = {}
    for c in system.couplings:
        states = pairs.setdefault((c.target, c.source), [])
        if c.state not in states:
            states.append(c.state)
    out["couplings"] = [{"target": t, "source": s, "states": st} for (t, s), st in pairs.items()]
    out["lyapunov"] = [{"kind": ly.kind, "subsystems": list(ly.subsystems), "settings": ly.settings}
                       for ly in system.lyapunov]
    out["steps"] = list(system.strategy.steps)
    return out


def run(args) -> int:
    from cvnl_lang.semantics import check_model

    system, diagnostics = check_model(args.file)
    errors = [d for d in diagnostics if d.severity == "error"]
    if args.json:
        print(json.dumps(summary(system, diagnostics), indent=2, sort_keys=False))
    else:
        for d in diagnostics:
            print(d.render(), file=sys.stderr)
        if errors:
            print(f"{len(errors)} error{'s' if len(errors) != 1 else ''}", file=sys.stderr)
        else:
            n_states = sum(s.dim for s in system.subsystems)
            n_pairs = len({(c.target, c.source) for c in system.couplings})
            print(f"{args.file}: ok: network {system.network}, {len(system.subsystems)} subsystems, "
                  f"{n_states} states, {n_pairs} couplings; steps: {', '.join(system.strategy.steps) or 'none'}")
    return 3 if errors else 0
