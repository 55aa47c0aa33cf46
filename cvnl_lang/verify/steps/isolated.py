"""Step 0: each subsystem alone — its quadratic and neural (or polynomial) certificates.

Every level is computed directly as one certified extreme-level query (built in
``compiler/passes/queries.py``):
* quadratic local level c_loc: the largest c with 2||P Dg||_F <= λmin(Q) − margin on
  {xᵀPx <= c} ∩ box, capped so the ellipsoid stays strictly inside the box;
* isolated ROA level c2 (any candidate): the largest c2 with ∇V·f <= −ε on the band
  c1 <= V <= c2, capped below the minimum of V on the box boundary (sublevel set off the boundary);
* neural inner level c1: the largest c with {V <= c} ⊂ {xᵀPx <= c2_P} (inclusion into the
  quadratic ROA), and V(0) <= c1 so the set is non-empty (trained nets have V(0) != 0).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

from cvnl_lang.compiler.obligation import Constraint
from cvnl_lang.compiler.passes import queries as Q
from cvnl_lang.compiler.rational import to_fraction
from cvnl_lang.verify.contract import Answer

# Levels are placed strictly inside certified bounds by this relative gap.
GAP = Fraction(1, 10 ** 6)


def below(x: Fraction) -> Fraction:
    """A rational strictly below x (x > 0)."""
    return x - abs(x) * GAP if x != 0 else Fraction(-1, 10 ** 12)


def above(x: Fraction) -> Fraction:
    return x + abs(x) * GAP if x != 0 else Fraction(1, 10 ** 12)


@dataclass
class IsolatedLevels:
    subsystem: str
    kind: str
    inner: Fraction | None     # c1 (quadratic: the local level)
    outer: Fraction | None     # c2: the isolated ROA level
    box_cap: Fraction | None
    ok: bool
    notes: list[str] = field(default_factory=list)
    entries: list = field(default_factory=list)


def ellipsoid_box_cap(der_sub, ir, name) -> Fraction:
    """Largest c (strict) with {xᵀPx <= c} inside the open box: max|x_k| = sqrt(c (P^-1)_kk)."""
    Pinv = der_sub.P.inv()
    sub = ir.subsystem(name)
    cap = None
    for k, st in enumerate(sub.states):
        half = min(-Fraction(st.lo), Fraction(st.hi))
        if half <= 0:
            return Fraction(0)
        q = to_fraction(Pinv[k, k])
        ck = half * half / q
        cap = ck if cap is None else min(cap, ck)
    return below(cap)


def boundary_cap(ctx, cand) -> Fraction | None:
    """Certified strict lower bound of min V over the box boundary (None: unknown)."""
    syms = cand_symbols(ctx, cand)
    box = Q.box_of(ctx.ir, cand.subsystem, syms)
    best = None
    for k, s in enumerate(syms):
        for side, val in (("lo", box[s][0]), ("hi", box[s][1])):
            face = dict(box)
            face[s] = (val, val)
            e = ctx.ledger.sup(Q.face_minimum(ctx.ir, cand, s, side, face), ctx.level_tol)
            if e.answer != Answer.BOUNDED:
                return None
            m = -Fraction(e.bound)  # min V on this face >= m
            best = m if best is None else min(best, m)
    return below(best) if best is not None else None


def cand_symbols(ctx, cand):
    return ctx.der.subsystems[cand.subsystem].symbols


def largest_level_where(ctx, cand, violating: list[Constraint], tag: str, kind: str) -> Fraction | None:
    """Strict certified lower bound of inf{V : x in box, x in violating region}; None = unknown.
    An empty violating region returns +inf as None-free sentinel handled by the caller (Fraction(10**9))."""
    e = ctx.ledger.sup(Q.level(ctx.ir, cand, violating, tag, kind), ctx.level_tol)
    if e.answer == Answer.EMPTY:
        return Fraction(10 ** 9)
    if e.answer != Answer.BOUNDED:
        return None
    return below(-Fraction(e.bound))


def recorded(fn):
    """Attach the ledger entries a level computation used to its result."""
    def wrapper(ctx, *args):
        with ctx.ledger.recording() as rec:
            out = fn(ctx, *args)
        out.entries = rec.entries
        return out
    wrapper.__name__ = fn.__name__
    wrapper.__doc__ = fn.__doc__
    return wrapper


@recorded
def quadratic_isolated(ctx, name: str) -> IsolatedLevels:
    d = ctx.der.subsystems[name]
    cand = ctx.candidates["quadratic"][name]
    cap = ellipsoid_box_cap(d, ctx.ir, name)
    # local: 4 ||P Dg||_F^2 >= (λmin(Q) − margin)^2 is the violating region
    thr = (ctx.lam_min_Q_lower(name) - ctx.margin) / 2
    notes = []
    if thr <= 0:
        return IsolatedLevels(name, "quadratic", None, None, cap, False, ["λmin(Q) <= margin"])
    c_loc = largest_level_where(ctx, cand, Q.local_violation(d, thr), "local", "local")
    if c_loc is None:
        return IsolatedLevels(name, "quadratic", None, None, cap, False, ["local level query unknown"])
    c_loc = min(c_loc, cap)
    c2 = largest_level_where(ctx, cand, Q.decrease_violation(cand, d.f, c_loc, ctx.eps), "quad_roa", "quad_roa")
    if c2 is None:
        return IsolatedLevels(name, "quadratic", c_loc, None, cap, False, ["ROA level query unknown"])
    c2 = min(c2, cap)
    return IsolatedLevels(name, "quadratic", c_loc, c2, cap, c2 >= c_loc, notes)


@recorded
def learned_isolated(ctx, name: str, kind: str, quad: IsolatedLevels) -> IsolatedLevels:
    """Neural or polynomial candidate: inclusion into the quadratic ROA, then the isolated band."""
    d = ctx.der.subsystems[name]
    cand = ctx.candidates[kind][name]
    if not quad.ok or quad.outer is None:
        return IsolatedLevels(name, kind, None, None, None, False, ["no quadratic ROA to include into"])
    Vq = ctx.candidates["quadratic"][name].V
    c1 = largest_level_where(ctx, cand, Q.outside(Vq, quad.outer), f"{kind}_incl", "neural_incl")
    if c1 is None:
        return IsolatedLevels(name, kind, None, None, None, False, ["inclusion query unknown"])
    cap = boundary_cap(ctx, cand)
    if cap is None:
        return IsolatedLevels(name, kind, c1, None, None, False, ["box boundary query unknown"])
    c1 = min(c1, cap)
    # non-empty: V(0) <= c1 certified on the point box {0}
    e0 = ctx.ledger.sup(Q.value_at_origin(ctx.ir, cand, kind), ctx.level_tol)
    if e0.answer != Answer.BOUNDED or Fraction(e0.bound) >= c1:
        return IsolatedLevels(name, kind, c1, None, cap, False, [f"V(0) is not below the inner level {float(c1):.4g}"])
    c2 = largest_level_where(ctx, cand, Q.decrease_violation(cand, d.f, c1, ctx.eps),
                             f"{kind}_roa", "neural_roa" if kind == "neural" else "poly_roa")
    if c2 is None:
        return IsolatedLevels(name, kind, c1, None, cap, False, ["band level query unknown"])
    c2 = min(c2, cap)
    return IsolatedLevels(name, kind, c1, c2, cap, c2 >= c1, [])
