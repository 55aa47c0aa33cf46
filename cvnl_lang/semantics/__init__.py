"""Front end: `.net` file -> checked, lowered SystemIR.

    load_model(path) -> SystemIR            raises ModelError with all diagnostics of the failing stage
    check_model(path) -> (SystemIR | None, [Diagnostic])

Stages: parse (E0xx) -> imports and templates (E1xx) -> instantiation, names, couplings, domains
(E1xx/E2xx) -> size and degree of the lowered expressions (E214/E215) -> Lyapunov specs and
strategy (E3xx) -> origin checks (E204/E205). Each stage reports every error it finds; the next
stage runs only if the previous one had none.
Imports only lark and the pure-Python IR (sympy only in the rare origin check that needs it).
"""
from __future__ import annotations

from pathlib import Path

from cvnl_lang.compiler import ir
from cvnl_lang.diagnostics import Diagnostic, DiagnosticBag, ModelError, Span, merge_instances

__all__ = ["load_model", "check_model", "lower_module"]


def _dedupe(diags: list[Diagnostic]) -> list[Diagnostic]:
    """A mistake in a loop or a template used ten times is reported once, with its instances in a note."""
    return merge_instances(diags)


def _raise(bag: DiagnosticBag) -> None:
    if bag.has_errors:
        raise ModelError(_dedupe(bag.items))


def load_model(path: str | Path) -> ir.SystemIR:
    from cvnl_lang.semantics import loader

    bag = DiagnosticBag()
    model = loader.load(path, bag)
    _raise(bag)
    try:
        return lower_module(model, bag)
    except RecursionError:  # parameters substituted into each other can still nest too deeply
        bag.error("E213", "the model's expressions nest too deeply to process", None,
                  hint="simplify parameter definitions that build on each other")
        raise ModelError(_dedupe(bag.items)) from None


def lower_module(model, bag: DiagnosticBag) -> ir.SystemIR:
    from cvnl_lang.semantics.checks import check_limits, check_origin
    from cvnl_lang.semantics.expressions import EvalError
    from cvnl_lang.semantics.lyapunov import lower_lyapunov
    from cvnl_lang.semantics.model import NetworkBuilder
    from cvnl_lang.semantics.strategy import lower_verify
    from cvnl_lang.syntax import nodes

    root = model.root
    nets = [it for it in root.items if isinstance(it, nodes.Network)]
    if not nets:
        bag.error("E108", "no `network { ... }` in this file", Span(root.path, 1, 1, 1, 2),
                  hint="a model file declares one network; library files are imported")
        _raise(bag)
    for extra in nets[1:]:
        bag.error("E102", f"a second network `{extra.name}`: one network per file", extra.span)
    net = nets[0]
    built = NetworkBuilder(model, bag).build(net)
    if not built.subsystems and not bag.has_errors:
        bag.error("E203", f"network `{net.name}` declares no subsystems", net.span,
                  hint="add `subsystem NAME { ... }` or `subsystem NAME = Template(...)`")
    _raise(bag)
    check_limits(built.subsystems, built.couplings, bag, built.eq_spans)
    _raise(bag)

    subsystems = {s.name: s for s in built.subsystems}
    model_dir = Path(root.path).resolve().parent
    lyapunov: list[ir.LyapunovIR] = []
    for d in built.lyapunov:
        try:
            lyapunov += lower_lyapunov(d.stmt, d.scope, subsystems, model_dir)
        except EvalError:
            continue
    if len(built.verify) > 1:
        bag.error("E102", "a second `verify` block: one per network", built.verify[1].stmt.span)
    vscope = built.verify[0].scope if built.verify else built.scope
    try:
        strategy = lower_verify(built.verify[0].stmt if built.verify else None, vscope, list(subsystems),
                                lyapunov, model_dir)
    except EvalError:
        strategy = ir.StrategyIR()
    _raise(bag)

    if strategy.options.get("system") != "fault_on":   # a fault moves the equilibrium: that is its point
        check_origin(built.subsystems, built.couplings, bag, built.eq_spans)
    _raise(bag)
    return ir.SystemIR(net.name, tuple(built.subsystems), tuple(built.couplings), tuple(lyapunov), strategy,
                       source=str(root.path))


def check_model(path: str | Path) -> tuple[ir.SystemIR | None, list[Diagnostic]]:
    """For `cvnlc check --json`: the IR (or None) and every diagnostic, warnings included."""
    try:
        return load_model(path), []
    except ModelError as e:
        return None, list(e.diagnostics)
