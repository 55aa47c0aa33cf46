"""`cvnlc check FILE [--json]`: parse and check a model; exit 0 when valid, 3 with diagnostics.

After the front end (which imports only lark) finds no error, the isolated subsystems are linearised
as `verify` will linearise them, so a subsystem whose A_i = Df_i(0) is not Hurwitz (E250), or which
the derivation cannot linearise exactly (E251, E252), is reported here too. That step imports sympy,
so it is imported only then."""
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


def linearisation_diagnostics(system) -> list:
    """E250 / E251 / E252 of the subsystems of a model the front end accepted (the derivation's own test)."""
    from cvnl_lang.compiler.passes.derive import stability_diagnostics
    from cvnl_lang.diagnostics import Diagnostic, Span

    try:
        return stability_diagnostics(system)
    except RecursionError:  # as in the front end: nesting beyond what sympy's recursive walks take
        return [Diagnostic("E213", "the model's expressions nest too deeply to linearise",
                           Span(system.source, 1, 1, 1, 2),
                           hint="simplify parameter definitions that build on each other")]


def run(args) -> int:
    from cvnl_lang.exit_codes import EXIT_MODEL, EXIT_OK
    from cvnl_lang.semantics import check_model

    system, diagnostics = check_model(args.file)
    # a fault-on model's origin is no equilibrium (that is its point): it is never linearised
    if system is not None and system.strategy.options.get("system") != "fault_on":
        diagnostics = diagnostics + linearisation_diagnostics(system)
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
    return EXIT_MODEL if errors else EXIT_OK
