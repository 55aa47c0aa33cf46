"""Template instantiation, loops and couplings: the network body -> subsystems and couplings.

Statements run in source order for parameters and loops; state equations are lowered after all
states of their subsystem are declared, and couplings, Lyapunov specs and `verify` after all
subsystems exist, so a model may list them in any order.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

from cvnl_lang.compiler import ir
from cvnl_lang.diagnostics import DiagnosticBag, Span
from cvnl_lang.syntax import ast
from cvnl_lang.semantics.expressions import (EvalError, Scope, as_int, evaluate, indexed_name, require_const,
                                             resolve_lvalue)
from cvnl_lang.semantics.loader import LoadedModel
from cvnl_lang.semantics.values import Const, ListVal, Sym, Value, literal_value, value_text

MAX_LOOP_ITERATIONS = 100_000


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


def _note(span: Span | None, what: str) -> tuple[str, ...]:
    return (f"in {what} at {span}",) if span is not None else ()


# ---------------------------------------------------------------- loops
def loop_bindings(f: ast.For, scope: Scope) -> list[dict[str, Value]]:
    """One dict of loop-variable values per iteration."""
    def num(k: int) -> Const:
        return Const(ir.Num(str(k)), Fraction(k))

    src = f.source
    if isinstance(src, ast.RangeSource):
        if len(f.vars) != 1:
            raise scope.error("E209", "a range gives one loop variable", src.span)
        lo = as_int(evaluate(src.lo, scope), src.lo.span, scope, "a range bound")
        hi = as_int(evaluate(src.hi, scope), src.hi.span, scope, "a range bound")
        if hi - lo + 1 > MAX_LOOP_ITERATIONS:
            raise scope.error("E209", f"loop over more than {MAX_LOOP_ITERATIONS} values", src.span)
        return [{f.vars[0]: num(k)} for k in range(lo, hi + 1)]
    e = src.expr
    if isinstance(e, ast.Call) and e.fn == "nonzeros":
        if len(e.args) != 1:
            raise scope.error("E107", "nonzeros() takes one matrix", e.span)
        m = evaluate(e.args[0], scope)
        rows = _matrix(m, e.args[0].span, scope)
        if len(f.vars) not in (2, 3):
            raise scope.error("E209", "nonzeros(M) gives (i, j) or (i, j, value)", src.span)
        out = []
        for i, row in enumerate(rows, start=1):
            for j, c in enumerate(row, start=1):
                if c.value is None:
                    raise scope.error("E209", f"entry [{i}][{j}] is not an exact number", e.args[0].span)
                if c.value != 0:
                    b = {f.vars[0]: num(i), f.vars[1]: num(j)}
                    if len(f.vars) == 3:
                        b[f.vars[2]] = c
                    out.append(b)
        return out
    v = evaluate(e, scope)
    if not isinstance(v, ListVal):
        raise scope.error("E209", "a for loop runs over a range a..b, a list or nonzeros(M)", src.span)
    out = []
    for item in v.items:
        if len(f.vars) == 1:
            out.append({f.vars[0]: item})
        elif isinstance(item, ListVal) and len(item.items) == len(f.vars):
            out.append(dict(zip(f.vars, item.items)))
        else:
            raise scope.error("E209", f"each item must be a list of {len(f.vars)} values", src.span)
    return out


def _matrix(v: Value, span, scope: Scope) -> list[list[Const]]:
    if not isinstance(v, ListVal) or not all(isinstance(r, ListVal) for r in v.items):
        raise scope.error("E209", "expected a matrix (a list of rows)", span)
    rows = []
    for r in v.items:
        if not all(isinstance(c, Const) for c in r.items):
            raise scope.error("E209", "matrix entries must be numbers", span)
        rows.append(list(r.items))
    return rows


def _bind_loop(scope: Scope, binding: dict[str, Value], span) -> Scope:
    inner = scope.child()
    for k, v in binding.items():
        inner.values[k] = v
    return inner


# ---------------------------------------------------------------- subsystem bodies
class _SubsystemBuilder:
    def __init__(self, name: str, scope: Scope, owner_span: Span | None, eq_spans_out: dict):
        self.eq_spans_out = eq_spans_out
        self.name = name
        self.scope = scope
        self.states: list[ir.StateIR] = []
        self.state_spans: dict[str, Span | None] = {}
        self.ders: list[tuple[str, ast.Der, Scope]] = []
        self.owner_span = owner_span

    def run(self, body, scope: Scope) -> None:
        for s in body:
            try:
                self.stmt(s, scope)
            except EvalError:
                continue

    def stmt(self, s, scope: Scope) -> None:
        if isinstance(s, ast.Param):
            if s.name in scope.values:
                raise scope.error("E102", f"`{s.name}` is already defined", s.span)
            scope.values[s.name] = evaluate(s.value, scope)
        elif isinstance(s, ast.For):
            for b in loop_bindings(s, scope):
                self.run(s.body, _bind_loop(scope, b, s.span))
        elif isinstance(s, ast.StateDecl):
            self.state(s, scope)
        elif isinstance(s, ast.Der):
            name = resolve_lvalue(s.target, scope)
            self.ders.append((name, s, scope))
        else:
            raise scope.error("E209", "this statement is not allowed in a subsystem", s.span)

    def state(self, s: ast.StateDecl, scope: Scope) -> None:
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
        if lo.value >= hi.value:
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
                                   hint=f"declared states: {', '.join(own) or 'none'}")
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


def bind_arguments(tpl: ast.Template, args: tuple[ast.Arg, ...], caller: Scope, inner: Scope,
                   call_span: Span | None) -> dict[str, Value] | None:
    """Template parameters <- call arguments (positional, then named, then defaults)."""
    params = list(tpl.params)
    names = [p.name for p in params]
    given: dict[str, tuple[ast.Arg, Value | str]] = {}
    ok = True
    positional_done = False
    for k, a in enumerate(args):
        if a.name is None:
            if positional_done:
                caller.error("E105", "a positional argument after a named one", a.span)
                ok = False
                continue
            if k >= len(params):
                caller.error("E105", f"{tpl.name} takes {len(params)} argument{'s' if len(params) != 1 else ''}, "
                             f"got {len(args)}", a.span, notes=(f"{tpl.name}({', '.join(names)})",))
                ok = False
                continue
            pname = params[k].name
        else:
            positional_done = True
            pname = a.name
            if pname not in names:
                from cvnl_lang.semantics.expressions import _suggest
                caller.error("E105", f"{tpl.name} has no parameter `{pname}`", a.span,
                             hint=_suggest(pname, names) or f"parameters: {', '.join(names) or 'none'}")
                ok = False
                continue
        if pname in given:
            caller.error("E102", f"argument `{pname}` is given twice", a.span)
            ok = False
            continue
        decl = params[names.index(pname)]
        try:
            if decl.is_state:
                if not isinstance(a.value, ast.Name):
                    raise caller.error("E209", f"`{pname}` expects a state name (e.g. x1)", a.value.span)
                given[pname] = (a, a.value.id)
            else:
                given[pname] = (a, evaluate(a.value, caller))
        except EvalError:
            ok = False
            given[pname] = (a, None)  # reported already; not "missing" too
    values: dict[str, Value] = {}
    for p in params:
        if p.name in given:
            a, v = given[p.name]
            if v is None:
                continue
            if p.is_state:
                inner.state_params[p.name] = (v, a.value.span)
            else:
                if isinstance(v, Sym):
                    caller.error("E209", f"argument `{p.name}` must be a constant", a.value.span)
                    ok = False
                    continue
                values[p.name] = v
                inner.values[p.name] = v
        elif p.default is not None:
            try:
                v = evaluate(p.default, inner)
                values[p.name] = v
                inner.values[p.name] = v
            except EvalError:
                ok = False
        else:
            caller.error("E105", f"missing argument `{p.name}` for {tpl.name}", call_span,
                         notes=(f"{tpl.name}({', '.join(names)})",))
            ok = False
    return values if ok else None


# ---------------------------------------------------------------- network
class NetworkBuilder:
    def __init__(self, model: LoadedModel, bag: DiagnosticBag):
        self.model = model
        self.bag = bag
        self.built = Built()
        self.sub_spans: dict[str, Span | None] = {}
        self.pending_couplings: list[Deferred] = []

    def build(self, net: ast.Network) -> Built:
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

    def run(self, body, scope: Scope) -> None:
        for s in body:
            try:
                self.stmt(s, scope)
            except EvalError:
                continue

    def stmt(self, s, scope: Scope) -> None:
        if isinstance(s, ast.Param):
            if s.name in scope.values:
                raise scope.error("E102", f"`{s.name}` is already defined", s.span)
            scope.values[s.name] = evaluate(s.value, scope)
        elif isinstance(s, ast.For):
            for b in loop_bindings(s, scope):
                self.run(s.body, _bind_loop(scope, b, s.span))
        elif isinstance(s, (ast.SubsystemInst, ast.SubsystemInline)):
            self.subsystem(s, scope)
        elif isinstance(s, (ast.CouplingInst, ast.CouplingInline)):
            self.pending_couplings.append(Deferred(s, scope.child()))
        elif isinstance(s, ast.Lyapunov):
            self.built.lyapunov.append(Deferred(s, scope.child()))
        elif isinstance(s, ast.Verify):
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
        if isinstance(s, ast.SubsystemInline):
            b = _SubsystemBuilder(name, scope, s.span, self.built.eq_spans)
            inner = scope.child()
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
        inner = Scope(self.bag, notes=_note(s.span, f"subsystem {name} = {tpl.name}(...)"))
        values = bind_arguments(tpl, s.args, scope, inner, s.span)
        if values is None:
            return
        b = _SubsystemBuilder(name, inner, s.span, self.built.eq_spans)
        b.run(tpl.body, inner)
        params = {k: _param_json(v) for k, v in values.items()}
        self.built.subsystems.append(b.finish(tpl.name, params))

    # -- couplings
    def coupling(self, s, scope: Scope) -> None:
        target = self._coupled(s.target, scope)
        source = self._coupled(s.source, scope)
        if target == source:
            raise scope.error("E210", f"a coupling connects two different subsystems, not {target} to itself",
                              s.span)
        subsystems = scope.subsystems
        if isinstance(s, ast.CouplingInline):
            sc = scope.child(coupling=(target, source))
            for d in s.body:
                try:
                    self._coupling_term(d, sc, target, source, d.span)
                except EvalError:
                    continue
            return
        ref = self.model.templates.get(s.template)
        if ref is None or not ref.template.is_coupling:
            from cvnl_lang.semantics.expressions import _suggest
            cps = [n for n, r in self.model.templates.items() if r.template.is_coupling]
            what = "is a subsystem template, not a coupling template" if ref is not None else "is not a known coupling template"
            raise scope.error("E101", f"`{s.template}` {what}", s.span,
                              hint=_suggest(s.template, cps) or (f"coupling templates: {', '.join(sorted(cps))}" if cps
                                                                  else "import couplings"))
        tpl = ref.template
        inner = Scope(self.bag, subsystems=subsystems, coupling=(target, source),
                      notes=_note(s.span, f"coupling {target} <- {source} = {tpl.name}(...)"))
        if bind_arguments(tpl, s.args, scope, inner, s.span) is None:
            return
        self._coupling_body(tpl.body, inner, target, source, s.span)

    def _coupling_body(self, body, scope: Scope, target: str, source: str, span) -> None:
        for st in body:
            try:
                if isinstance(st, ast.Der):
                    self._coupling_term(st, scope, target, source, span)
                elif isinstance(st, ast.Param):
                    if st.name in scope.values:
                        raise scope.error("E102", f"`{st.name}` is already defined", st.span)
                    scope.values[st.name] = evaluate(st.value, scope)
                elif isinstance(st, ast.For):
                    for b in loop_bindings(st, scope):
                        self._coupling_body(st.body, _bind_loop(scope, b, st.span), target, source, span)
                else:
                    raise scope.error("E209", "a coupling may only add terms (`der x += ...`)", st.span)
            except EvalError:
                continue

    def _coupled(self, lv: ast.LValue, scope: Scope) -> str:
        name = resolve_lvalue(lv, scope)
        if name not in (scope.subsystems or {}):
            from cvnl_lang.semantics.expressions import _suggest
            raise scope.error("E101", f"unknown subsystem `{name}`", lv.span,
                              hint=_suggest(name, scope.subsystems or ()))
        return name

    def _coupling_term(self, d: ast.Der, scope: Scope, target: str, source: str, span) -> None:
        if d.op != "+=":
            raise scope.error("E209", "a coupling adds a term: write `der x += ...`", d.span)
        state = resolve_lvalue(d.target, scope)
        state_span = d.target.span
        if not d.target.indices and state in scope.state_params:
            state, arg_span = scope.state_params[state]
            state_span = arg_span or state_span
        if state not in scope.subsystems[target]:
            raise scope.error("E202", f"subsystem {target} has no state `{state}`", state_span,
                              hint=f"its states: {', '.join(scope.subsystems[target])}")
        v = evaluate(d.expr, scope)
        if isinstance(v, ListVal):
            raise scope.error("E209", "a coupling term must be a number expression", d.expr.span)
        # a template's term is reported at the user's `coupling ... = T(...)` line, not inside the stdlib
        self.built.couplings.append(ir.CouplingIR(target, source, state, v.expr, span))
