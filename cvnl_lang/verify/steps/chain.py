"""Steps 1–3 of the paper: network local stability and the reach chains.

Reach chain (Proposition 2, applied repeatedly, Jacobi style). Given outer levels v^m:
  for every subsystem i, with every source x_j relaxed to a box B_j ⊇ V_j(v_j^m) (certified),
  c_i^{m+1} = sup{ V_i(x_i) : V_i <= v_i^m, ∇V_i·(f_i + Σ_j G_ij) >= ε for some x_j in B_j }
  (reach_direct), certified from above; then V(v^m) reaches V(c^{m+1}) ⊂ V(v^m) in finite time.
All gains of iteration m use the sets of iterate m only (the paper's code updated levels in place,
Gauss–Seidel, which Proposition 2 does not justify). The chain stops once V(c) lies inside the
target set (Step 1's local set for quadratics; for neural candidates, the levels whose sets lie
inside Step 2's certified set). Gains g_ij (ineq4) are also computed and recorded: reach via
gains (ineq5) is implied by reach_direct, which is never looser.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from fractions import Fraction

import sympy as sp

from cvnl_lang.compiler.obligation import Constraint
from cvnl_lang.verify.steps.isolated import above, to_fraction
from cvnl_lang.verify.steps.mmatrix import SubsystemBounds, build_lambda, find_p, is_certified
from cvnl_lang.verify.steps.queries import box_of, lie_derivative, query, relax_sources


REACH_REL_TOL = 1e-3
GUIDE_ROOM = Fraction(1, 25)   # guided band proofs start this fraction of the band above the estimate
GUIDE_BOXES = 200_000          # and give up early (then the sup query decides): a box budget, not a
                               # wall-clock limit, so the certificate does not depend on machine load
REPORT_GAIN_TOL = 1e-3         # the reach gains g_ij of a chain closed by reach_direct are reported,
                               # not used (no ineq5 file rests on them): certified upper bounds within
                               # this of the sup (the certificate lists each one's lower bound too);
                               # 1e-4 cost a third more of the pipeline's gain time (d3 2x30: +2.7 s)
FAIL_FAST_BUDGET_DIVISOR = 8   # optional (fail-fast) attempts get an eighth of that budget


def sqrt_upper(x: Fraction) -> Fraction:
    """A rational r >= sqrt(x), close to it."""
    if x <= 0:
        return Fraction(0)
    r = Fraction(float(x) ** 0.5).limit_denominator(10 ** 12)
    while r * r < x:
        r = r * (1 + Fraction(1, 10 ** 9)) + Fraction(1, 10 ** 15)
    return r


def split_by_groups(expr: sp.Expr, groups) -> list[sp.Expr] | None:
    """expr = sum of parts, part k depending only on group k (constants go to part 0); else None."""
    parts = [sp.Integer(0) for _ in groups]
    sets = [set(g) for g in groups]
    for term in sp.Add.make_args(expr):
        free = term.free_symbols
        for k, g in enumerate(sets):
            if free <= g:
                parts[k] += term
                break
        else:
            return None
    return parts


def frac_level(x) -> Fraction:
    return x if isinstance(x, Fraction) else Fraction(x)


# ------------------------------------------------------------------ step 1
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


def qbox(ctx, n: str, level: Fraction) -> dict:
    """Root box for a query over {xᵀP_n x <= level} ∩ box: the ellipsoid's exact bounding box."""
    d = ctx.der.subsystems[n]
    return ellipsoid_box(d.P, d.symbols, level, box_of(ctx.ir, n, d.symbols))


def self_sup_queries(ctx, id_prefix: str, c: dict[str, Fraction], goal_of) -> list:
    """One query ``<id_prefix>.<S>`` per subsystem: sup goal_of(derivation) over {V_S <= c_S}."""
    out = []
    for s in ctx.ir.subsystems:
        n, d = s.name, ctx.der.subsystems[s.name]
        Vq = ctx.candidates["quadratic"][n].V
        out.append(query(f"{id_prefix}.{n}", "local", d.symbols, qbox(ctx, n, c[n]), [Constraint(Vq, None, c[n])],
                         goal_of(d), {}, ctx.origin(n), {"subsystem": n, "level": c[n]}))
    return out


def pair_sup_queries(ctx, id_: str, t: str, s: str, expr: sp.Expr, c: dict[str, Fraction]) -> list:
    """Queries whose sups add up to an upper bound of sup ``expr`` over both quadratic sets
    {V_t <= c_t} x {V_s <= c_s}: a target part and a source part when ``expr`` splits so (two sups
    over one subsystem each, ids ``<id>.target`` / ``<id>.source``), else one query ``<id>``."""
    der = ctx.der
    parts = split_by_groups(expr, [der.subsystems[t].symbols, der.subsystems[s].symbols])
    if parts is not None:
        pieces = [(f"{id_}.{side}", n, part) for side, n, part in (("target", t, parts[0]), ("source", s, parts[1]))]
    else:
        pieces = [(id_, None, expr)]
    out = []
    for piece_id, n, part in pieces:
        if part == 0:
            continue
        names_ = [n] if n else [t, s]
        syms = [x for m in names_ for x in der.subsystems[m].symbols]
        box = {k: v for m in names_ for k, v in qbox(ctx, m, c[m]).items()}
        region = [Constraint(ctx.candidates["quadratic"][m].V, None, c[m]) for m in names_]
        out.append(query(piece_id, "local_gain", syms, box, region, part, {}, ctx.coupling_origin(t, s),
                         {"target": t, "source": s, "levels": [c[t], c[s]]}))
    return out


def _network_local(ctx, c: dict[str, Fraction], p_hint=None) -> LocalResult:
    """r_ii and r_ij for the levels c (all queries independent: decided as one batch), then Λ and p."""
    ir, der = ctx.ir, ctx.der
    names = [s.name for s in ir.subsystems]
    self_queries = self_sup_queries(ctx, "local", c, lambda d: sp.Add(*[e ** 2 for e in d.P * d.Dg]))
    pair_queries = []  # (coupling, query)
    for (t, s), cd in der.couplings.items():
        frob2 = sp.expand(sp.Add(*[e ** 2 for e in der.subsystems[t].P * cd.DG]))
        pair_queries += [((t, s), q) for q in pair_sup_queries(ctx, f"local_gain.{t}.{s}", t, s, frob2, c)]
    answers = ctx.ledger.sup_many(self_queries + [q for _, q in pair_queries], ctx.gain_tol)
    if any(e.answer == "UNKNOWN" for e in answers):
        return LocalResult(False, c, None)
    r_self = {n: sqrt_upper(Fraction(e.bound)) if e.answer == "BOUNDED" else Fraction(0)
              for n, e in zip(names, answers)}
    totals = {key: Fraction(0) for key in der.couplings}
    for (key, _q), e in zip(pair_queries, answers[len(names):]):
        totals[key] += Fraction(e.bound) if e.answer == "BOUNDED" else 0
    r_pair = {key: sqrt_upper(total) for key, total in totals.items()}
    bounds = {n: SubsystemBounds(ctx.lam_min_Q_lower(n), ctx.lam_min_P_lower(n), ctx.lam_max_P_upper(n))
              for n in names}
    lam = build_lambda(names, bounds, r_self, r_pair)
    p = None
    if p_hint is not None and set(p_hint) == set(names):
        hint = [Fraction(p_hint[n]) for n in names]
        p = hint if is_certified(lam, hint, [c[n] for n in names]) else None
    p = p or find_p(lam, [c[n] for n in names])
    return LocalResult(p is not None, c, dict(zip(names, p)) if p else None, r_self, r_pair, lam, bounds=bounds)


# ------------------------------------------------------------------ steps 2 and 3
@dataclass
class ChainResult:
    ok: bool
    kind: str
    start: dict[str, Fraction]
    levels: list[dict[str, Fraction]]          # v^0, c^1, c^2, ...
    gains: list[dict[tuple[str, str], Fraction]]
    failed_at: str | None = None
    reason: str = ""
    entries: list = field(default_factory=list)
    fail_fast: bool = False   # the mode it ran in: a rerun in the same mode asks the same queries
    boxes: list[dict[str, dict]] = field(default_factory=list)  # per iteration: the source boxes used


def ellipsoid_box(P: sp.Matrix, syms, level: Fraction, full: dict) -> dict:
    """Exact enclosure of {xᵀPx <= level}: |x_k| <= sqrt(level (P^-1)_kk), rounded up rationally."""
    Pinv = P.inv()
    out = {}
    for k, s in enumerate(syms):
        half = sqrt_upper(level * to_fraction(Pinv[k, k]))
        out[s] = (max(full[s][0], -half), min(full[s][1], half))
    return out


def source_states(ctx) -> set:
    """State symbols that some coupling reads from its source subsystem."""
    cached = getattr(ctx, "_source_states", None)
    if cached is None:
        cached = set()
        for (t, s), cd in ctx.der.couplings.items():
            cached |= set(ctx.der.subsystems[s].symbols) & set().union(*[e.free_symbols for e in cd.G])
        object.__setattr__(ctx, "_source_states", cached)
    return cached


def _source_box_queries(ctx, kind: str, name: str, level: Fraction) -> list:
    """[(state, sign, query)] bounding ±x_k over {V_name <= level} for the states couplings read."""
    d = ctx.der.subsystems[name]
    syms = d.symbols
    full = box_of(ctx.ir, name, syms)
    cand = ctx.candidates[kind][name]
    used = source_states(ctx)
    out = []
    for s in syms:
        if s not in used:  # no coupling reads this state: the subsystem's box is enough
            continue
        for sign in (1, -1):
            out.append((s, sign, query(f"srcbox.{kind}.{name}.{s.name.split('.')[-1]}{'+' if sign > 0 else '-'}",
                                       "box", syms, full, [Constraint(cand.V, None, level)], sign * s, cand.functions,
                                       ctx.origin(name), {"subsystem": name, "level": level})))
    return out


def source_boxes(ctx, kind: str, levels: dict[str, Fraction]) -> dict[str, dict]:
    """Certified boxes enclosing {x in box_j : V_j(x) <= level_j} for every subsystem: exact for
    quadratics, else from sups of ±x_k (the queries of all subsystems decided as one batch)."""
    if kind == "quadratic":
        return {n: ellipsoid_box(ctx.der.subsystems[n].P, ctx.der.subsystems[n].symbols, lv,
                                 box_of(ctx.ir, n, ctx.der.subsystems[n].symbols)) for n, lv in levels.items()}
    plans = {n: _source_box_queries(ctx, kind, n, lv) for n, lv in levels.items()}
    answers = iter(ctx.ledger.sup_many([q for plan in plans.values() for _s, _sign, q in plan], ctx.box_tol))
    return {n: _box_from(ctx, n, [(s, sign, next(answers)) for s, sign, _q in plan]) for n, plan in plans.items()}


def _box_from(ctx, name: str, answers) -> dict:
    """The subsystem's box, narrowed on each state by the certified bounds of ±x_k."""
    full = box_of(ctx.ir, name, ctx.der.subsystems[name].symbols)
    found: dict = {}
    for s, sign, e in answers:
        if e.answer == "EMPTY":
            found[(s, sign)] = Fraction(0)
        elif e.answer != "BOUNDED":
            found[(s, sign)] = full[s][1] if sign > 0 else -full[s][0]
        else:
            found[(s, sign)] = Fraction(e.bound)
    out = dict(full)
    for s in {s for s, _ in found}:
        hi, neg_lo = found[(s, 1)], found[(s, -1)]
        out[s] = (max(full[s][0], -neg_lo), min(full[s][1], hi))
    return out


def coupling_terms(ctx, kind: str, target: str):
    """[(source, ∇V_i · G_ij)] for every source of ``target``."""
    cand = ctx.candidates[kind][target]
    out = []
    for (t, s), cd in ctx.der.couplings.items():
        if t == target:
            out.append((s, sp.Add(*[g * Gk for g, Gk in zip(cand.grad, list(cd.G))])))
    return out


def chain(ctx, kind: str, start: dict[str, Fraction], target: dict[str, Fraction], max_iter: int = 40,
          stall: float = 1e-4, guide=None, fail_fast: bool = False) -> ChainResult:
    """guide: a ChainEstimator; its estimated inner levels are tried first as plain band proofs
    (cheap when they hold with a little room), falling back to the certified sup query.
    fail_fast (with a guide): give up instead of falling back, for optional attempts whose failure
    would cost a long sup query (a failed attempt proves nothing either way)."""
    with ctx.ledger.recording() as rec:
        res = _chain(ctx, kind, start, target, max_iter, stall, guide, fail_fast and guide is not None)
    res.entries = rec.entries
    res.fail_fast = fail_fast and guide is not None
    return res


def _chain(ctx, kind, start, target, max_iter, stall, guide=None, fail_fast=False) -> ChainResult:
    names = [s.name for s in ctx.ir.subsystems]
    v = dict(start)
    levels, gains_seq, boxes_seq = [dict(v)], [], []
    for _ in range(max_iter):
        if all(v[n] <= target[n] for n in names):
            return ChainResult(True, kind, start, levels, gains_seq, boxes=boxes_seq)
        boxes = source_boxes(ctx, kind, v)
        boxes_seq.append(boxes)
        queries = []
        for n in names:
            cand = ctx.candidates[kind][n]
            d = ctx.der.subsystems[n]
            syms = d.symbols
            total = lie_derivative(cand, d.f)
            extra_vars, extra_box = [], {}
            for s, term in coupling_terms(ctx, kind, n):
                relaxed, left = relax_sources(term, boxes[s])
                extra_vars += left
                extra_box.update({x: boxes[s][x] for x in left})
                total = total + relaxed
            variables = list(syms) + extra_vars
            region = [Constraint(cand.V, None, v[n]), Constraint(total, -ctx.eps, None)]
            # root box: the certified enclosure of {V_n <= v_n} (smaller than the subsystem's box)
            queries.append(query(f"reach_direct.{n}", "reach_direct", variables, {**boxes[n], **extra_box}, region,
                                 cand.V, cand.functions, ctx.origin(n), {"subsystem": n, "outer": v[n], "kind": kind}))
        c = {}
        guess = guide.step(v, target) if guide is not None else None
        if guess is None and fail_fast:
            # the (conservative) estimate sees no contraction: try the whole band down to the target
            guess = {n: float(min(target[n], v[n])) for n in names}
        if guess is not None:
            bands = []
            for n, q in zip(names, queries):
                g = Fraction(guess[n]).limit_denominator(1 << 40)
                ci = min(g + GUIDE_ROOM * (v[n] - g), v[n])  # a little room makes the proof cheap
                bands.append(replace(q, id=f"reach_band.{n}", region=(Constraint(q.goal, ci, v[n]),),
                                     goal=q.region[1].expr, bound=-ctx.eps, meta={**q.meta, "inner": ci}))
            budget = GUIDE_BOXES // FAIL_FAST_BUDGET_DIVISOR if fail_fast else GUIDE_BOXES
            for n, e in zip(names, ctx.ledger.prove_many(bands, max_boxes=budget)):
                if e.answer == "PROVED":
                    c[n] = e.obligation.region[0].lo
        rest = [(n, q) for n, q in zip(names, queries) if n not in c]
        if fail_fast and rest:
            return ChainResult(False, kind, start, levels, gains_seq, rest[0][0], "guided band proof failed (fail fast)")
        # tolerance relative to the levels: a violating sliver at the top of a band (the failing case)
        # would otherwise be resolved to 1e-4 at great cost, only to report no contraction
        tol = max(ctx.level_tol, REACH_REL_TOL * float(min(v.values())))
        for n, e in zip([n for n, _ in rest], ctx.ledger.sup_many([q for _, q in rest], tol)):
            if e.answer == "EMPTY":
                c[n] = min(target[n], v[n])
            elif e.answer == "BOUNDED":
                c[n] = above(Fraction(e.bound))
            else:
                return ChainResult(False, kind, start, levels, gains_seq, n, "reach query unknown")
            if c[n] > v[n]:
                return ChainResult(False, kind, start, levels, gains_seq, n,
                                   f"{n} does not contract: inner level {float(c[n]):.5g} > outer {float(v[n]):.5g}")
        progress = max(float((v[n] - c[n]) / v[n]) for n in names)
        levels.append(dict(c))
        v = c
        if progress < stall and not all(v[n] <= target[n] for n in names):
            return ChainResult(False, kind, start, levels, gains_seq, None, "the chain stalled")
    ok = all(v[n] <= target[n] for n in names)
    return ChainResult(ok, kind, start, levels, gains_seq, None, "" if ok else "iteration cap reached",
                       boxes=boxes_seq)


def add_gains(ctx, res: ChainResult) -> None:
    """Gains g_ij (ineq4) of every iteration of a certified chain, for the certificate and SMT files.
    Computed once the chain is chosen (search attempts skip them): reach_direct does not need them."""
    names = [s.name for s in ctx.ir.subsystems]
    with ctx.ledger.recording() as rec:
        planned = []  # (iteration, (target, source), query): every iteration's gains as one batch
        for it, v in enumerate(res.levels[:-1]):
            boxes = source_boxes(ctx, res.kind, v)
            for n in names:
                cand = ctx.candidates[res.kind][n]
                syms = ctx.der.subsystems[n].symbols
                for s, term in coupling_terms(ctx, res.kind, n):
                    relaxed, left = relax_sources(term, boxes[s])
                    if left:
                        continue
                    planned.append((it, (n, s), query(f"gain.{n}.{s}", "gain", syms, boxes[n],
                                                      [Constraint(cand.V, None, v[n])], relaxed, cand.functions,
                                                      ctx.coupling_origin(n, s),
                                                      {"target": n, "source": s, "levels": [v[n], v[s]]})))
        answers = ctx.ledger.sup_many([q for _, _, q in planned], max(ctx.gain_tol, REPORT_GAIN_TOL))
        res.gains = [{} for _ in res.levels[:-1]]
        for (it, key, _q), g in zip(planned, answers):
            if g.answer == "BOUNDED":
                res.gains[it][key] = Fraction(g.bound)
    res.entries += rec.entries
