"""Independent confirmation of a counterexample or witness point in arb ball arithmetic.

A refutation (and a sup witness's lower bound) rests on one torch point evaluation; an error
there (a float slip in an enclosure) would turn a true claim into a reported false one. Before
such a point is reported it is evaluated once more by ``cvnl_lang.verify.arb``'s BoxEvaluator on
the degenerate box [pt, pt] -- code that shares nothing with the torch path -- and it stands
only when the ball arithmetic confirms it: the point lies in the exact box, every region
constraint holds on a finite ball, and (for a refutation) the goal's ball lies above the bound.
"""
from __future__ import annotations

import math
from fractions import Fraction

import flint

from cvnl_lang.compiler.obligation import Obligation


def _arb_of(q: Fraction) -> flint.arb:
    return flint.arb(flint.fmpq(q.numerator, q.denominator))


def _float_below(b: flint.arb) -> float:
    """The largest float not above the ball's lower end (the ball is finite)."""
    lower = b.lower()
    f = float(lower)
    return math.nextafter(f, -math.inf) if flint.arb(f) > lower else f


def _goal_ball_in_region(ob: Obligation, point: list[float]) -> flint.arb | None:
    """The goal's ball at ``point`` when the point provably lies in the obligation's region
    (exact box and constraints), else None."""
    if not all(Fraction(ob.box[v][0]) <= Fraction(x) <= Fraction(ob.box[v][1])
               for v, x in zip(ob.variables, point)):
        return None
    from cvnl_lang.verify.arb.evaluate import BoxEvaluator
    saved = flint.ctx.prec
    try:
        ev = BoxEvaluator(ob.variables, point, point, ob.functions)
        for c in ob.region:
            X, _ = ev.eval(c.expr)
            if not X.is_finite():
                return None
            if c.lo is not None and not X >= _arb_of(Fraction(c.lo)):
                return None
            if c.hi is not None and not X <= _arb_of(Fraction(c.hi)):
                return None
        X, _ = ev.eval(ob.goal)
        return X if X.is_finite() else None
    except (ValueError, ArithmeticError):   # not evaluable there: nothing is confirmed
        return None
    finally:
        flint.ctx.prec = saved


def confirms_violation(ob: Obligation, point: list[float], bound: Fraction) -> bool:
    """Ball arithmetic shows that ``point`` is a region point with goal > bound."""
    X = _goal_ball_in_region(ob, point)
    return X is not None and bool(X > _arb_of(Fraction(bound)))


def confirmed_lower(ob: Obligation, point: list[float]) -> float | None:
    """A float lower bound of the goal at ``point`` from ball arithmetic, when the point provably
    lies in the region; None otherwise."""
    X = _goal_ball_in_region(ob, point)
    return None if X is None else _float_below(X)


def confirmed_witness(ob: Obligation, witness: dict[str, float], lower: float) -> tuple[float, dict | None]:
    """(lower, witness) of a sup, kept only as far as ball arithmetic confirms them: the witness
    must lie in the region there, and the lower bound becomes the smaller of the two evaluations'."""
    arb_lower = confirmed_lower(ob, [witness[str(v)] for v in ob.variables])
    if arb_lower is None:
        return -math.inf, None
    return min(lower, arb_lower), witness
