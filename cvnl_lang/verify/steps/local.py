"""Step 1 of the paper (Proposition 1): network local stability in the paper's gain bounds.

For levels c_i, the sups r_ii of ||P_i Dg_i||_F over {V_i <= c_i} and r_ij of ||P_i DG_ij||_F over
{V_i <= c_i} x {V_j <= c_j} (all one batch of independent queries, built in
``compiler/passes/queries.py``) give the comparison matrix Λ (``mmatrix.build_lambda``); a p > 0 with
Λp < 0 and p_i <= c_i certifies prod {V_i <= p_i} (``mmatrix.find_p``). The weighted form is in
``local_weighted.py``; both return a ``LocalResult``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

from cvnl_lang.compiler.passes import queries as Q
from cvnl_lang.compiler.rational import sqrt_upper
from cvnl_lang.verify.contract import Answer
from cvnl_lang.verify.steps.mmatrix import SubsystemBounds, build_lambda, find_p, is_certified


@dataclass
class LocalResult:
    ok: bool
    c: dict[str, Fraction]
    p: dict[str, Fraction] | None
    r_self: dict[str, Fraction] = field(default_factory=dict)
    r_pair: dict[tuple[str, str], Fraction] = field(default_factory=dict)
    lam: list[list[Fraction]] | None = None
    scale: Fraction | None = None
    entries: list = field(default_factory=list)
    bounds: dict[str, SubsystemBounds] = field(default_factory=dict)
    form: str = "paper"                          # which gain bounds built Λ (see local_weighted.py)
    p_w: dict[str, Fraction] | None = None       # weighted form: p in w = sqrt(V) units (p = p_w^2)
    decay: dict[str, Fraction] = field(default_factory=dict)       # weighted form: mu_i with Q~_i >= mu_i P_i
    r_own: dict[tuple[str, str], Fraction] = field(default_factory=dict)  # weighted form: a_ij


def network_local(ctx, c: dict[str, Fraction], p_hint: dict[str, Fraction] | None = None) -> LocalResult:
    """p_hint: a p to keep if it still certifies (an incremental run keeps the targets it had)."""
    with ctx.ledger.recording() as rec:
        res = _network_local(ctx, c, p_hint)
    res.entries = rec.entries
    return res


def decide_sups(ctx, form: str, c: dict[str, Fraction]):
    """Step 1's sups for the levels c as one batch: (per-subsystem sups, {slot: summed pair sups}),
    or None when one is unknown (an empty set's sup counts 0)."""
    names = [s.name for s in ctx.ir.subsystems]
    self_queries = Q.local_sups(ctx.ir, ctx.der, form, c)
    pair_queries = Q.pair_sups(ctx.ir, ctx.der, form, c)
    answers = ctx.ledger.sup_many(self_queries + [q for _, q in pair_queries], ctx.gain_tol)
    if any(e.answer == Answer.UNKNOWN for e in answers):
        return None
    own = {n: Fraction(e.bound) if e.answer == Answer.BOUNDED else Fraction(0) for n, e in zip(names, answers)}
    totals: dict = {}
    for (slot, _q), e in zip(pair_queries, answers[len(names):]):
        totals[slot] = totals.get(slot, Fraction(0)) + (Fraction(e.bound) if e.answer == Answer.BOUNDED else 0)
    return own, totals


def eigen_bounds(ctx, names) -> dict[str, SubsystemBounds]:
    return {n: SubsystemBounds(ctx.lam_min_Q_lower(n), ctx.lam_min_P_lower(n), ctx.lam_max_P_upper(n))
            for n in names}


def _network_local(ctx, c: dict[str, Fraction], p_hint=None) -> LocalResult:
    names = [s.name for s in ctx.ir.subsystems]
    sups = decide_sups(ctx, "paper", c)
    if sups is None:
        return LocalResult(False, c, None)
    own, totals = sups
    r_self = {n: sqrt_upper(own[n]) for n in names}
    r_pair = {key: sqrt_upper(totals.get(key, Fraction(0))) for key in ctx.der.couplings}
    bounds = eigen_bounds(ctx, names)
    lam = build_lambda(names, bounds, r_self, r_pair)
    p = None
    if p_hint is not None and set(p_hint) == set(names):
        hint = [Fraction(p_hint[n]) for n in names]
        p = hint if is_certified(lam, hint, [c[n] for n in names]) else None
    p = p or find_p(lam, [c[n] for n in names])
    return LocalResult(p is not None, c, dict(zip(names, p)) if p else None, r_self, r_pair, lam, bounds=bounds)
