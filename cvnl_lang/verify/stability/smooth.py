"""Is the network's vector field smooth near the origin? Lyapunov's indirect method needs it.

An unstable linearisation proves the origin unstable only for a vector field that is C^1 near it.
Sums, products and non-negative integer powers are polynomial. Any other node is judged at the
value its argument takes at the origin, u0:

* a power b^e: e a non-negative integer, or b(0) != 0 for a negative integer e, or b(0) > 0;
* a function F(u) (sin, atan, log, abs, ...): F(u0) and F'(u0) (sympy's derivative) are finite
  reals, and every kink of F' (a sign or abs in it) is away from u0. So abs(u) needs u0 != 0,
  log(u) needs u0 > 0, tan(u) needs cos(u0) != 0.

By continuity each condition then holds near the origin too. Anything else counts as not smooth,
so nothing is refuted on it.
"""
from __future__ import annotations

import sympy as sp

_KINKS = (sp.sign, sp.Abs)
_NOT_SMOOTH = (sp.Heaviside, sp.DiracDelta, sp.Piecewise, sp.Min, sp.Max, sp.floor, sp.ceiling)


def not_smooth_at_origin(exprs, symbols) -> str | None:
    """Why the expressions may not be C^1 near the origin of ``symbols``, or None when they are."""
    origin = {s: sp.Integer(0) for s in symbols}
    for expr in exprs:
        why = _walk(expr, origin)
        if why is not None:
            return why
    return None


def _walk(e: sp.Expr, origin: dict) -> str | None:
    if e.is_Atom:
        return None
    if isinstance(e, sp.Pow):
        base, power = e.args
        if not power.is_number:
            return f"{e} has a variable exponent"
        if not (power.is_integer and power >= 0):
            b0 = base.xreplace(origin)
            ok = (b0.is_zero is False) if power.is_integer else (b0.is_positive is True)
            if not ok:
                return f"{e} is not smooth at the origin"
    elif isinstance(e, sp.Function) and len(e.args) == 1:
        why = _function(e, e.args[0].xreplace(origin))
        if why is not None:
            return why
    elif not isinstance(e, (sp.Add, sp.Mul)):
        return f"{type(e).__name__} in {e} is not known to be smooth"
    for a in e.args:
        why = _walk(a, origin)
        if why is not None:
            return why
    return None


def _function(e: sp.Expr, u0: sp.Expr) -> str | None:
    x = sp.Dummy("u", real=True)
    applied = e.func(x)
    derivative = sp.diff(applied, x)
    if derivative.has(*_NOT_SMOOTH):
        return f"{e} is not smooth (its derivative {derivative})"
    for kink in derivative.atoms(*_KINKS):
        if kink.args[0].xreplace({x: u0}).is_zero is not False:
            return f"{e} is not differentiable where its argument vanishes"
    for value in (applied.xreplace({x: u0}), derivative.xreplace({x: u0})):
        if not (value.is_finite is True and value.is_real is True):
            return f"{e} is not smooth at the origin ({value} there)"
    return None
