"""Static checks on the lowered model: f_i(0) = 0 and G_ij(0, 0) = 0 (E204, E205).

Evaluation at the origin is exact (Fractions; sin 0 = 0, cos 0 = 1, ...). Only when that cannot
decide (e.g. a term cos(1) - cos(1)) is sympy imported, on the IR tree, never on user text.
"""
from __future__ import annotations


from cvnl_lang.compiler import ir
from cvnl_lang.diagnostics import DiagnosticBag
from cvnl_lang.semantics.values import eval_at_origin, fraction_text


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
            eq = eq_spans.get((s.name, state))
            # an equation from a template is reported where the user instantiated it
            at, notes = (s.span, (f"the equation is at {eq}",)) if s.template and s.span else (eq or s.span, ())
            bag.error("E204", f"f(0) != 0: the equation of {s.name}.{state} is {residual} at the origin", at,
                      notes=notes, hint="the origin must be an equilibrium; shift coordinates so that f(0) = 0")
    for c in couplings:
        zero, residual = _residual(c.expr)
        if not zero:
            bag.error("E205", f"G(0, 0) != 0: the coupling term {c.target} <- {c.source} into {c.state} "
                      f"is {residual} at the origin", c.span,
                      hint="a coupling term must vanish when both subsystems are at the origin")
