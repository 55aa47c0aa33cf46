"""Static checks on the lowered model: the size of each expression (E214, E215), then
f_i(0) = 0 and G_ij(0, 0) = 0 (E204, E205).

Evaluation at the origin is exact (Fractions; sin 0 = 0, cos 0 = 1, ...). Only when that cannot
decide (e.g. a term cos(1) - cos(1)) is sympy imported, on the IR tree, never on user text.
"""
from __future__ import annotations

import math

from cvnl_lang.compiler import ir
from cvnl_lang.diagnostics import DiagnosticBag, Instance
from cvnl_lang.semantics.values import MAX_DEGREE, MAX_EXPONENT, eval_at_origin, fraction_text, literal_value

# A parameter is substituted wherever it is used and a sum(k in a..b: ...) is expanded, so the
# lowered expression can be far larger and deeper than its source (which the parser bounds).
# Every later pass walks lowered expressions recursively, sympy's differentiation among them,
# which at Python's default recursion limit fails between 100 and 150 levels of sin(sin(...)).
MAX_LOWERED_PARTS = 1_000_000
MAX_LOWERED_DEPTH = 100


def _children(e: ir.Expr) -> tuple:
    if isinstance(e, ir.Neg):
        return (e.arg,)
    if isinstance(e, ir.Bin):
        return (e.left, e.right)
    if isinstance(e, ir.Pow):
        return (e.base, e.exponent)
    if isinstance(e, ir.Call):
        return e.args
    return ()


def _power_size(exponent: ir.Expr) -> int:
    """|n| for a constant exponent n, rounded up (an upper bound when it is not rational)."""
    try:
        n = literal_value(exponent.text) if isinstance(exponent, ir.Num) else eval_at_origin(exponent)
    except ZeroDivisionError:
        n = None
    return MAX_EXPONENT if n is None else math.ceil(abs(n))


def measure(e: ir.Expr) -> tuple[int, int, int]:
    """(parts, depth, degree in the states) of a lowered expression.

    A subtree that parameters share is counted wherever it occurs but visited once, so this is
    linear in the distinct nodes however large the expansion. Degrees add under `*` and multiply
    under a constant power; a function application or a quotient has the degree of its largest
    argument (an estimate of the work it gives the verifier, not a polynomial degree)."""
    memo: dict[int, tuple[int, int, int]] = {}  # id(node) -> measure; the tree keeps every node alive
    stack: list[tuple[ir.Expr, bool]] = [(e, False)]
    while stack:
        node, children_done = stack.pop()
        if id(node) in memo:
            continue
        kids = _children(node)
        if not children_done:
            stack.append((node, True))
            stack.extend((k, False) for k in kids if id(k) not in memo)
            continue
        ms = [memo[id(k)] for k in kids]
        parts = 1 + sum(m[0] for m in ms)
        depth = 1 + max((m[1] for m in ms), default=0)
        if isinstance(node, ir.Var):
            degree = 1
        elif isinstance(node, ir.Bin) and node.op == "*":
            degree = ms[0][2] + ms[1][2]
        elif isinstance(node, ir.Pow):
            base, exponent = ms
            degree = base[2] * _power_size(node.exponent) if exponent[2] == 0 else base[2] + exponent[2]
        else:
            degree = max((m[2] for m in ms), default=0)
        memo[id(node)] = (parts, depth, degree)
    return memo[id(e)]


def _limit_problem(e: ir.Expr) -> tuple[str, str, str | None] | None:
    """(code, what is wrong, note) for an expression beyond the limits, else None."""
    parts, depth, degree = measure(e)
    if parts > MAX_LOWERED_PARTS:
        return ("E215", f"has {parts:,} parts as lowered (parameters substituted, sums expanded), more than "
                f"the limit {MAX_LOWERED_PARTS:,}", None)
    if depth > MAX_LOWERED_DEPTH:
        return ("E215", f"nests {depth:,} levels deep as lowered (parameters substituted, sums expanded), "
                f"more than the limit {MAX_LOWERED_DEPTH}", None)
    if degree > MAX_DEGREE:
        return ("E214", f"has degree {degree:,} in the states, more than the limit {MAX_DEGREE}",
                "degrees add in products and multiply in powers: (x^a)^b has degree a*b")
    return None


def _coupling_instance(c: ir.CouplingIR) -> Instance:
    """A loop of couplings reports one term's problem once, with the pairs in a note."""
    return Instance(f"{c.target} <- {c.source}")


def _equation_site(s: ir.SubsystemIR, state: str, eq_spans: dict) -> tuple[object, tuple[str, ...]]:
    """Where to report a problem with an equation: a template's equation at the instantiation."""
    eq = eq_spans.get((s.name, state))
    if s.template and s.span:
        return s.span, (f"the equation is at {eq}",)
    return eq or s.span, ()


def check_limits(subsystems: list[ir.SubsystemIR], couplings: list[ir.CouplingIR], bag: DiagnosticBag,
                 eq_spans: dict[tuple[str, str], object]) -> None:
    for s in subsystems:
        for state, rhs in s.equations.items():
            problem = _limit_problem(rhs)
            if problem:
                code, what, note = problem
                at, notes = _equation_site(s, state, eq_spans)
                bag.error(code, f"the equation of {s.name}.{state} {what}", at,
                          notes=notes + ((note,) if note else ()), instance=Instance(s.name))
    for c in couplings:
        problem = _limit_problem(c.expr)
        if problem:
            code, what, note = problem
            bag.error(code, f"the coupling term {c.target} <- {c.source} into {c.state} {what}", c.span,
                      notes=(note,) if note else (), instance=_coupling_instance(c))


def _residual(e: ir.Expr) -> tuple[bool, str]:
    """(is zero at the origin, residual text)."""
    try:
        v = eval_at_origin(e)
    except ZeroDivisionError as z:
        return False, f"undefined ({z})"
    if v is not None:
        return v == 0, fraction_text(v)
    return _residual_sympy(e)


def _residual_sympy(e: ir.Expr) -> tuple[bool, str]:
    import sympy as sp

    from cvnl_lang.compiler.symbolic import to_sympy

    expr = to_sympy(e)
    at0 = sp.simplify(expr.subs({s: 0 for s in expr.free_symbols}))
    if at0 == 0:
        return True, "0"
    if at0.is_zero is False or at0.is_number:
        return False, str(at0)
    return False, f"{at0} (could not be shown to be 0)"


def check_origin(subsystems: list[ir.SubsystemIR], couplings: list[ir.CouplingIR], bag: DiagnosticBag,
                 eq_spans: dict[tuple[str, str], object]) -> None:
    for s in subsystems:
        for state, rhs in s.equations.items():
            zero, residual = _residual(rhs)
            if zero:
                continue
            at, notes = _equation_site(s, state, eq_spans)
            bag.error("E204", f"f(0) != 0: the equation of {s.name}.{state} is {residual} at the origin", at,
                      notes=notes, hint="the origin must be an equilibrium; shift coordinates so that f(0) = 0",
                      instance=Instance(s.name))
    for c in couplings:
        zero, residual = _residual(c.expr)
        if not zero:
            bag.error("E205", f"G(0, 0) != 0: the coupling term {c.target} <- {c.source} into {c.state} "
                      f"is {residual} at the origin", c.span,
                      hint="a coupling term must vanish when both subsystems are at the origin",
                      instance=_coupling_instance(c))
