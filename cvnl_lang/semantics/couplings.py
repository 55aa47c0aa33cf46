"""Couplings: `coupling S[i] <- S[j]: der x += ...` and `coupling S[i] <- S[j] = Template(...)`.

A coupling term G_ij is added to one state equation of the target i and may reference only the
states of i and j (E201 otherwise); inside a coupling template `target` is i and `source` is j.
"""
from __future__ import annotations

from cvnl_lang.compiler import ir
from cvnl_lang.diagnostics import did_you_mean
from cvnl_lang.syntax import nodes
from cvnl_lang.semantics.expressions import EvalError, Scope, _suggest, define_param, evaluate, resolve_lvalue
from cvnl_lang.semantics.binding import bind_arguments, bind_loop, loop_bindings, note
from cvnl_lang.semantics.values import ListVal


class CouplingLowering:
    """Mixed into NetworkBuilder: needs ``self.model`` (templates) and ``self.built.couplings``."""

    def coupling(self, s, scope: Scope) -> None:
        target = self._coupled(s.target, scope)
        source = self._coupled(s.source, scope)
        if target == source:
            raise scope.error("E210", f"a coupling connects two different subsystems, not {target} to itself",
                              s.span)
        subsystems = scope.subsystems
        instance = scope.named_instance(f"{target} <- {source}")
        if isinstance(s, nodes.CouplingInline):
            sc = scope.child(coupling=(target, source), instance=instance)
            for d in s.body:
                try:
                    self._coupling_term(d, sc, target, source, d.span)
                except EvalError:
                    continue
            return
        ref = self.model.templates.get(s.template)
        if ref is None or not ref.template.is_coupling:
            cps = [n for n, r in self.model.templates.items() if r.template.is_coupling]
            what = "is a subsystem template, not a coupling template" if ref is not None else "is not a known coupling template"
            raise scope.error("E101", f"`{s.template}` {what}", s.span,
                              hint=_suggest(s.template, cps) or (f"coupling templates: {', '.join(sorted(cps))}" if cps
                                                                  else "import couplings"))
        tpl = ref.template
        inner = Scope(self.bag, subsystems=subsystems, coupling=(target, source), expansions=scope.expansions,
                      notes=note(s.span, f"coupling {target} <- {source} = {tpl.name}(...)"), instance=instance)
        if bind_arguments(tpl, s.args, scope, inner, s.span) is None:
            return
        self._coupling_body(tpl.body, inner, target, source, s.span)

    def _coupling_body(self, body, scope: Scope, target: str, source: str, span) -> None:
        for st in body:
            try:
                if isinstance(st, nodes.Der):
                    self._coupling_term(st, scope, target, source, span)
                elif isinstance(st, nodes.Param):
                    define_param(st, scope)
                elif isinstance(st, nodes.For):
                    for b in loop_bindings(st, scope):
                        self._coupling_body(st.body, bind_loop(scope, b, st.span), target, source, span)
                else:
                    raise scope.error("E209", "a coupling may only add terms (`der x += ...`)", st.span)
            except EvalError:
                continue

    def _coupled(self, lv: nodes.LValue, scope: Scope) -> str:
        name = resolve_lvalue(lv, scope)
        if name not in (scope.subsystems or {}):
            raise scope.error("E101", f"unknown subsystem `{name}`", lv.span,
                              hint=did_you_mean(name, scope.subsystems or (), "subsystems"))
        return name

    def _coupling_term(self, d: nodes.Der, scope: Scope, target: str, source: str, span) -> None:
        if d.op != "+=":
            raise scope.error("E209", "a coupling adds a term: write `der x += ...`", d.span)
        state = resolve_lvalue(d.target, scope)
        state_span = d.target.span
        if not d.target.indices and state in scope.state_params:
            state, arg_span = scope.state_params[state]
            state_span = arg_span or state_span
        if state not in scope.subsystems[target]:
            raise scope.error("E202", f"subsystem {target} has no state `{state}`", state_span,
                              hint=did_you_mean(state, scope.subsystems[target], "its states"))
        v = evaluate(d.expr, scope)
        if isinstance(v, ListVal):
            raise scope.error("E209", "a coupling term must be a number expression", d.expr.span)
        # a template's term is reported at the user's `coupling ... = T(...)` line, not inside the stdlib
        self.built.couplings.append(ir.CouplingIR(target, source, state, v.expr, span))
