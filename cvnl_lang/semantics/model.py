"""Template instantiation, loops and couplings: the network body -> subsystems and couplings.

Statements run in source order for parameters and loops; state equations are lowered after all
states of their subsystem are declared, and couplings, Lyapunov specs and `verify` after all
subsystems exist, so a model may list them in any order.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from cvnl_lang.compiler import ir
from cvnl_lang.diagnostics import DiagnosticBag, Span, did_you_mean
from cvnl_lang.syntax import nodes
from cvnl_lang.semantics.expressions import (EvalError, Scope, define_param, evaluate, require_const,
                                             resolve_lvalue)
from cvnl_lang.semantics.binding import bind_arguments, bind_loop, loop_bindings, note
from cvnl_lang.semantics.couplings import CouplingLowering
from cvnl_lang.semantics.loader import LoadedModel
from cvnl_lang.semantics.values import MAX_DOMAIN_BOUND, Const, ListVal, Value, value_text

@dataclass
class Deferred:
    stmt: object
    scope: Scope


@dataclass
class Built:
    subsystems: list[ir.SubsystemIR] = field(default_factory=list)
    couplings: list[ir.CouplingIR] = field(default_factory=list)
    lyapunov: list[Deferred] = field(default_factory=list)
    verify: list[Deferred] = field(default_factory=list)
    scope: Scope | None = None
    eq_spans: dict[tuple[str, str], Span | None] = field(default_factory=dict)  # (subsystem, state) -> der


# ---------------------------------------------------------------- statement bodies
class _BodyWalker:
    """Walks a block: parameters and loops are handled here for subsystem and network bodies
    alike; ``own_stmt`` handles the statements particular to each. An EvalError (already
    reported) skips just that statement, so one stage reports every error."""

    def run(self, body, scope: Scope) -> None:
        for s in body:
            try:
                self.stmt(s, scope)
            except EvalError:
                continue

    def stmt(self, s, scope: Scope) -> None:
        if isinstance(s, nodes.Param):
            define_param(s, scope)
        elif isinstance(s, nodes.For):
            for b in loop_bindings(s, scope):
                self.run(s.body, bind_loop(scope, b, s.span))
        else:
            self.own_stmt(s, scope)


# ---------------------------------------------------------------- subsystem bodies
class _SubsystemBuilder(_BodyWalker):
    def __init__(self, name: str, scope: Scope, owner_span: Span | None, eq_spans_out: dict):
        self.eq_spans_out = eq_spans_out
        self.name = name
        self.scope = scope
        self.states: list[ir.StateIR] = []
        self.state_spans: dict[str, Span | None] = {}
        self.ders: list[tuple[str, nodes.Der, Scope]] = []
        self.owner_span = owner_span

    def own_stmt(self, s, scope: Scope) -> None:
        if isinstance(s, nodes.StateDecl):
            self.state(s, scope)
        elif isinstance(s, nodes.Der):
            name = resolve_lvalue(s.target, scope)
            self.ders.append((name, s, scope))
        else:
            raise scope.error("E209", "this statement is not allowed in a subsystem", s.span)

    def state(self, s: nodes.StateDecl, scope: Scope) -> None:
        name = resolve_lvalue(s.target, scope)
        if name in self.state_spans:
            raise scope.error("E102", f"state `{name}` is declared twice", s.target.span,
                              notes=(f"first declared at {self.state_spans[name]}",))
        if name in scope.values:
            raise scope.error("E102", f"state `{name}` has the name of a parameter", s.target.span)
        self.state_spans[name] = s.span
        try:
            lo = require_const(evaluate(s.lo, scope), s.lo.span, scope, "a domain bound")
            hi = require_const(evaluate(s.hi, scope), s.hi.span, scope, "a domain bound")
            if lo.value is None or hi.value is None:
                raise scope.error("E209", "domain bounds must be exact numbers", s.span)
        except EvalError:
            # keep the state (with a placeholder box) so its equation does not also report "undeclared"
            self.states.append(ir.StateIR(name, "0", "0", s.span))
            raise
        too_large = [(c, e) for c, e in ((lo, s.lo), (hi, s.hi)) if abs(c.value) > MAX_DOMAIN_BOUND]
        for c, e in too_large:
            scope.error("E214", f"the domain bound {value_text(c)} of `{name}` is too large: domains lie within "
                        f"[-{MAX_DOMAIN_BOUND:,}, {MAX_DOMAIN_BOUND:,}]", e.span,
                        hint="scale the state so that its domain is a moderate box around the equilibrium")
        if too_large:
            pass  # once a bound is out of range, whether the box is empty or holds 0 adds nothing
        elif lo.value >= hi.value:
            scope.error("E206", f"the domain of `{name}` is empty: [{value_text(lo)}, {value_text(hi)}]",
                        s.span, hint="write the lower bound first, and make it smaller than the upper one")
        elif not (lo.value < 0 < hi.value):
            scope.error("E207", f"the domain of `{name}` excludes the origin: [{value_text(lo)}, {value_text(hi)}]",
                        s.span, hint="the equilibrium is at 0; shift coordinates so that 0 is inside the box")
        self.states.append(ir.StateIR(name, value_text(lo), value_text(hi), s.span))

    def finish(self, template: str | None, params: dict) -> ir.SubsystemIR:
        own = {st.name: self.name for st in self.states}
        equations: dict[str, ir.Expr] = {}
        eq_spans: dict[str, Span | None] = {}
        for name, d, scope in self.ders:
            sc = scope.child(states=own)
            try:
                if d.op != "=":
                    raise sc.error("E209", "a subsystem equation uses `=`; `+=` adds coupling terms", d.span)
                if name not in own:
                    raise sc.error("E202", f"equation for undeclared state `{name}`", d.target.span,
                                   hint=did_you_mean(name, own, "declared states") or "no state is declared")
                if name in equations:
                    raise sc.error("E102", f"state `{name}` has two equations", d.span,
                                   notes=(f"first equation at {eq_spans[name]}",))
                v = evaluate(d.expr, sc)
                if isinstance(v, ListVal):
                    raise sc.error("E209", "the right-hand side must be a number expression", d.expr.span)
                equations[name] = v.expr
                eq_spans[name] = d.span
            except EvalError:
                equations.setdefault(name, ir.Num("0"))  # keeps later checks quiet for this state
                eq_spans.setdefault(name, d.span)
        for st in self.states:
            if st.name not in equations:
                self.scope.error("E203", f"state `{st.name}` has no equation", st.span,
                                 hint=f"add `der {st.name} = ...`")
        if not self.states:
            self.scope.error("E203", f"subsystem {self.name} declares no states", self.owner_span)
        for state, sp in eq_spans.items():
            self.eq_spans_out[(self.name, state)] = sp
        ordered = {st.name: equations[st.name] for st in self.states if st.name in equations}
        return ir.SubsystemIR(self.name, template, params, tuple(self.states), ordered, self.owner_span)


def _param_json(v: Value):
    if isinstance(v, ListVal):
        return [_param_json(x) for x in v.items]
    if isinstance(v, Const):
        return value_text(v)
    return None


# ---------------------------------------------------------------- network
class NetworkBuilder(_BodyWalker, CouplingLowering):
    def __init__(self, model: LoadedModel, bag: DiagnosticBag):
        self.model = model
        self.bag = bag
        self.built = Built()
        self.sub_spans: dict[str, Span | None] = {}
        self.pending_couplings: list[Deferred] = []

    def build(self, net: nodes.Network) -> Built:
        scope = Scope(self.bag)
        self.run(net.body, scope)
        self.built.scope = scope
        subsystems = {s.name: tuple(s.state_names) for s in self.built.subsystems}
        for d in self.pending_couplings:
            try:
                self.coupling(d.stmt, d.scope.child(subsystems=subsystems))
            except EvalError:
                continue
        return self.built

    def own_stmt(self, s, scope: Scope) -> None:
        if isinstance(s, (nodes.SubsystemInst, nodes.SubsystemInline)):
            self.subsystem(s, scope)
        elif isinstance(s, (nodes.CouplingInst, nodes.CouplingInline)):
            self.pending_couplings.append(Deferred(s, scope.child()))
        elif isinstance(s, nodes.Lyapunov):
            self.built.lyapunov.append(Deferred(s, scope.child()))
        elif isinstance(s, nodes.Verify):
            self.built.verify.append(Deferred(s, scope.child()))
        else:
            raise scope.error("E209", "this statement is not allowed in a network", s.span)

    def _declare(self, name: str, span: Span | None, scope: Scope) -> None:
        if name in self.sub_spans:
            raise scope.error("E102", f"subsystem `{name}` is declared twice", span,
                              notes=(f"first declared at {self.sub_spans[name]}",))
        if name in scope.values:
            raise scope.error("E102", f"subsystem `{name}` has the name of a parameter", span)
        self.sub_spans[name] = span

    def subsystem(self, s, scope: Scope) -> None:
        name = resolve_lvalue(s.target, scope)
        self._declare(name, s.target.span, scope)
        if isinstance(s, nodes.SubsystemInline):
            inner = scope.child(instance=scope.named_instance(name))
            b = _SubsystemBuilder(name, inner, s.span, self.built.eq_spans)
            b.run(s.body, inner)
            self.built.subsystems.append(b.finish(None, {}))
            return
        ref = self.model.templates.get(s.template)
        if ref is None or ref.template.is_coupling:
            from cvnl_lang.semantics.expressions import _suggest
            subs = [n for n, r in self.model.templates.items() if not r.template.is_coupling]
            what = "is a coupling template" if ref is not None else "is not a known template"
            raise scope.error("E101", f"`{s.template}` {what}", s.span,
                              hint=_suggest(s.template, subs) or (f"templates: {', '.join(sorted(subs))}" if subs
                                                                   else "import a module, e.g. `import oscillators`"))
        tpl = ref.template
        inner = Scope(self.bag, notes=note(s.span, f"subsystem {name} = {tpl.name}(...)"),
                      expansions=scope.expansions, instance=scope.named_instance(name))
        values = bind_arguments(tpl, s.args, scope, inner, s.span)
        if values is None:
            return
        b = _SubsystemBuilder(name, inner, s.span, self.built.eq_spans)
        b.run(tpl.body, inner)
        params = {k: _param_json(v) for k, v in values.items()}
        self.built.subsystems.append(b.finish(tpl.name, params))
