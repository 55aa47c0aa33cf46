"""Steps 2-3 of the paper: the reach chains (Step 1 is in local.py and local_weighted.py).

Reach chain (Proposition 2, applied repeatedly, Jacobi style). Given outer levels v^m:
  for every subsystem i, with every source x_j relaxed to a box B_j ⊇ V_j(v_j^m) (certified) and
  every feature phi(x_j) of a coupling that separates (sin t_j, cos t_j, x_j^2: relax.sup_over_features)
  to its range over B_j (arb/ranges.py),
  c_i^{m+1} = sup{ V_i(x_i) : V_i <= v_i^m, ∇V_i·(f_i + Σ_j G_ij) >= ε for some x_j in B_j }
  (reach_direct), certified from above; then V(v^m) reaches V(c^{m+1}) ⊂ V(v^m) in finite time.
All gains of iteration m use the sets of iterate m only (the paper's code updated levels in place,
Gauss–Seidel, which Proposition 2 does not justify). The chain stops once V(c) lies inside the
target set (Step 1's local set for quadratics; for neural candidates, the levels whose sets lie
inside Step 2's certified set). Gains g_ij (ineq4) are also computed and recorded: reach via
gains (ineq5) is implied by reach_direct, which is never looser.

Each chain tells the progress reporter (``cvnl_lang.progress``, output only) its attempt number in
the step, its iteration and an ETA from the contraction of the iterations so far.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction

from cvnl_lang import progress

from cvnl_lang.compiler.passes import queries as Q
from cvnl_lang.compiler.passes.relax import band_statement
from cvnl_lang.verify.contract import Answer
from cvnl_lang.verify.arb.ranges import feature_range
from cvnl_lang.verify.steps.isolated import above


REACH_REL_TOL = 1e-3
GUIDE_ROOM = Fraction(1, 25)   # guided band proofs start this fraction of the band above the estimate
GUIDE_BOXES = 200_000          # and give up early (then the sup query decides): a box budget, not a
                               # wall-clock limit, so the certificate does not depend on machine load
REPORT_GAIN_TOL = 1e-3         # the reach gains g_ij of a chain closed by reach_direct are reported,
                               # not used (no ineq5 file rests on them), so a looser tolerance than the
                               # levels' is enough: the certificate lists each one's lower bound too
FAIL_FAST_BUDGET_DIVISOR = 8   # optional (fail-fast) attempts get an eighth of that budget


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


def source_states(ctx) -> set:
    """State symbols that some coupling reads from its source subsystem."""
    used = set()
    for (t, s), cd in ctx.der.couplings.items():
        used |= set(ctx.der.subsystems[s].symbols) & set().union(*[e.free_symbols for e in cd.G])
    return used


def _source_box_queries(ctx, kind: str, name: str, level: Fraction, used: set) -> list:
    """[(state, sign, query)] bounding ±x_k over {V_name <= level} for the states couplings read."""
    cand = ctx.candidates[kind][name]
    # a state no coupling reads needs no bound: the subsystem's box is enough
    return [(s, sign, Q.source_extent(ctx.ir, cand, s, sign, level))
            for s in ctx.der.subsystems[name].symbols if s in used for sign in (1, -1)]


def source_boxes(ctx, kind: str, levels: dict[str, Fraction]) -> dict[str, dict]:
    """Certified boxes enclosing {x in box_j : V_j(x) <= level_j} for every subsystem: exact for
    quadratics, else from sups of ±x_k (the queries of all subsystems decided as one batch)."""
    if kind == "quadratic":
        return {n: Q.sublevel_box(ctx.ir, ctx.der, n, lv) for n, lv in levels.items()}
    used = source_states(ctx)
    plans = {n: _source_box_queries(ctx, kind, n, lv, used) for n, lv in levels.items()}
    answers = iter(ctx.ledger.sup_many([q for plan in plans.values() for _s, _sign, q in plan], ctx.box_tol))
    return {n: _box_from(ctx, n, [(s, sign, next(answers)) for s, sign, _q in plan]) for n, plan in plans.items()}


def _box_from(ctx, name: str, answers) -> dict:
    """The subsystem's box, narrowed on each state by the certified bounds of ±x_k."""
    full = Q.box_of(ctx.ir, name, ctx.der.subsystems[name].symbols)
    found: dict = {}
    for s, sign, e in answers:
        if e.answer == Answer.EMPTY:
            found[(s, sign)] = Fraction(0)
        elif e.answer != Answer.BOUNDED:
            found[(s, sign)] = full[s][1] if sign > 0 else -full[s][0]
        else:
            found[(s, sign)] = Fraction(e.bound)
    out = dict(full)
    for s in {s for s, _ in found}:
        hi, neg_lo = found[(s, 1)], found[(s, -1)]
        out[s] = (max(full[s][0], -neg_lo), min(full[s][1], hi))
    return out


def chain(ctx, kind: str, start: dict[str, Fraction], target: dict[str, Fraction], max_iter: int = 40,
          stall: float = 1e-4, guide=None, fail_fast: bool = False) -> ChainResult:
    """guide: a ChainEstimator; its estimated inner levels are tried first as plain band proofs
    (cheap when they hold with a little room), falling back to the certified sup query.
    fail_fast (with a guide): give up instead of falling back, for optional attempts whose failure
    would cost a long sup query (a failed attempt proves nothing either way)."""
    with ctx.ledger.recording() as rec, _ChainProgress(max_iter, fail_fast and guide is not None) as track:
        res = _chain(ctx, kind, start, target, max_iter, stall, guide, fail_fast and guide is not None, track)
    res.entries = rec.entries
    res.fail_fast = fail_fast and guide is not None
    return res


def _chain(ctx, kind, start, target, max_iter, stall, guide=None, fail_fast=False, track=None) -> ChainResult:
    names = [s.name for s in ctx.ir.subsystems]
    v = dict(start)
    levels, gains_seq, boxes_seq = [dict(v)], [], []
    for _ in range(max_iter):
        if track is not None:
            track.iteration(levels, target)
        if all(v[n] <= target[n] for n in names):
            return ChainResult(True, kind, start, levels, gains_seq, boxes=boxes_seq)
        boxes = source_boxes(ctx, kind, v)
        boxes_seq.append(boxes)
        cands = ctx.candidates[kind]
        queries = [Q.reach_violation_in_boxes(ctx.ir, ctx.der, cands[n], cands, v, ctx.eps, boxes, kind,
                                              feature_range) for n in names]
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
                bands.append(band_statement(q, ci, ctx.eps, f"reach_band.{n}", {**q.meta, "inner": ci}))
            budget = GUIDE_BOXES // FAIL_FAST_BUDGET_DIVISOR if fail_fast else GUIDE_BOXES
            for n, e in zip(names, ctx.ledger.prove_many(bands, max_boxes=budget)):
                if e.answer == Answer.PROVED:
                    c[n] = e.obligation.region[0].lo
        rest = [(n, q) for n, q in zip(names, queries) if n not in c]
        if fail_fast and rest:
            return ChainResult(False, kind, start, levels, gains_seq, rest[0][0], "guided band proof failed (fail fast)")
        # tolerance relative to the levels: a violating sliver at the top of a band (the failing case)
        # would otherwise be resolved to 1e-4 at great cost, only to report no contraction
        tol = max(ctx.level_tol, REACH_REL_TOL * float(min(v.values())))
        for n, e in zip([n for n, _ in rest], ctx.ledger.sup_many([q for _, q in rest], tol)):
            if e.answer == Answer.EMPTY:
                c[n] = min(target[n], v[n])
            elif e.answer == Answer.BOUNDED:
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


class _ChainProgress:
    """One chain's progress line (output only): "chain 2: iteration 3 of at most 40, ~2 more" with
    an ETA at the pace of its iterations so far."""

    def __init__(self, max_iter: int, fail_fast: bool):
        reporter = progress.current()
        self.attempt = reporter.count("chain")
        self.max_iter, self.fail_fast = max_iter, fail_fast
        self._activity = reporter.activity(self._text(1, None))

    def __enter__(self):
        self.act = self._activity.__enter__()
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        return self._activity.__exit__(*exc)

    def _text(self, iteration: int, left: int | None) -> str:
        mode = " (fail fast)" if self.fail_fast else ""
        more = f", ~{left} more" if left else ""
        return f"chain {self.attempt}{mode}: iteration {iteration} of at most {self.max_iter}{more}"

    def iteration(self, levels: list[dict], target: dict) -> None:
        done = len(levels) - 1
        left = iterations_left(levels, target) if done else None
        eta = left * (time.perf_counter() - self.t0) / done if left is not None else None
        self.act.update(self._text(done + 1, left), eta)


def iterations_left(levels: list[dict], target: dict) -> int | None:
    """Iterations still needed if the chain goes on contracting as it has (its largest log-ratio of
    level to target falls by the same amount each iteration); None when it has not contracted or a
    target is not positive. A progress estimate only."""
    def gap(v):
        ratios = []
        for n, lv in v.items():
            lv, t = float(lv), float(target[n])
            if lv > t:
                if t <= 0:
                    return None
                ratios.append(math.log(lv / t))
        return max(ratios, default=0.0)
    first, last = gap(levels[0]), gap(levels[-1])
    if first is None or last is None or len(levels) < 2:
        return None
    if last <= 0:
        return 0
    per_iteration = (first - last) / (len(levels) - 1)
    return math.ceil(last / per_iteration - 1e-9) if per_iteration > 0 else None  # 1e-9: rounding of logs


def add_gains(ctx, res: ChainResult) -> None:
    """Gains g_ij (ineq4) of every iteration of a certified chain, for the certificate and SMT files.
    Computed once the chain is chosen (search attempts skip them): reach_direct does not need them."""
    names = [s.name for s in ctx.ir.subsystems]
    with ctx.ledger.recording() as rec:
        planned = []  # (iteration, (target, source), query): every iteration's gains as one batch
        for it, v in enumerate(res.levels[:-1]):
            boxes = source_boxes(ctx, res.kind, v)
            cands = ctx.candidates[res.kind]
            for n in names:
                for (t, s) in ctx.der.couplings:
                    # gains are reported for couplings affine in the source only: a feature-bounded
                    # coupling's gains would cost a query per iteration that no argument reads
                    q = Q.gain_in_boxes(ctx.ir, ctx.der, cands[n], cands[s], v[n], v[s], boxes) if t == n else None
                    if q is not None:
                        planned.append((it, (n, s), q))
        answers = ctx.ledger.sup_many([q for _, _, q in planned], max(ctx.gain_tol, REPORT_GAIN_TOL))
        res.gains = [{} for _ in res.levels[:-1]]
        for (it, key, _q), g in zip(planned, answers):
            if g.answer == Answer.BOUNDED:
                res.gains[it][key] = Fraction(g.bound)
    res.entries += rec.entries
