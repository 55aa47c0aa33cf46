"""The strategy engine: Step 0 (isolated certificates), Step 1 (network local stability),
Step 2 (quadratic reach), Step 3 (neural / polynomial reach), with two level searches.

* ``uniform``: the paper's search — one scale s (grid 1/128) applied to every isolated level.
* ``per_subsystem``: starting from the uniform answer, each subsystem's start level is raised on
  its own as far as the chain still closes, maximising the certified region.
Searches are steered by grid estimates (estimate.py); every reported level comes from a chain run
through the sound verifier (the ledger), so a search mistake costs area, never soundness.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from fractions import Fraction

from cvnl_lang.verify.pipeline import chain as chain_mod
from cvnl_lang.verify.pipeline.estimate import ChainEstimator, bisect_uniform
from cvnl_lang.verify.pipeline.ledger import Ledger
from cvnl_lang.verify.pipeline.numeric import NumericVerifier
from cvnl_lang.verify.pipeline.isolated import IsolatedLevels, below, learned_isolated, quadratic_isolated
from cvnl_lang.verify.pipeline.queries import box_of, query
from cvnl_lang.compiler.obligation import Constraint

SCALE_STEP = Fraction(1, 128)
# estimates are taken this much beyond the scale being tried (grid sups undershoot true sups)
ESTIMATE_MARGIN = Fraction(1, 50)
# per-subsystem search: keep this fraction of each estimated raise
ASCENT_BACKOFF = Fraction(3, 4)


@dataclass
class Context:
    ir: object
    der: object
    candidates: dict            # kind -> {subsystem: Candidate}
    ledger: object
    eps: Fraction
    margin: Fraction
    level_tol: float = 1e-4
    gain_tol: float = 1e-5
    box_tol: float = 1e-4

    def origin(self, name):
        try:
            return self.ir.subsystem(name).span
        except KeyError:
            return None

    def coupling_origin(self, t, s):
        for c in self.ir.couplings:
            if c.target == t and c.source == s:
                return c.span
        return None

    def lam_min_Q_lower(self, n):
        return self.der.subsystems[n].lam_min_Q_enclosure.lo

    def lam_min_P_lower(self, n):
        return self.der.subsystems[n].lam_min_P_enclosure.lo

    def lam_max_P_upper(self, n):
        return self.der.subsystems[n].lam_max_P_enclosure.hi


@dataclass
class StepRecord:
    name: str
    ok: bool
    levels: dict[str, Fraction] | None
    scale: Fraction | None
    wall_s: float
    detail: dict = field(default_factory=dict)


def _scaled(levels: dict, s) -> dict:
    return {n: Fraction(s) * v for n, v in levels.items()}


def step0(ctx, kinds: list[str]) -> dict[str, dict[str, IsolatedLevels]]:
    out = {"quadratic": {n.name: quadratic_isolated(ctx, n.name) for n in ctx.ir.subsystems}}
    for k in kinds:
        if k != "quadratic":
            out[k] = {n.name: learned_isolated(ctx, n.name, k, out["quadratic"][n.name]) for n in ctx.ir.subsystems}
    return out


def step1(ctx, iso_q: dict[str, IsolatedLevels]) -> StepRecord:
    """Largest uniform scale s (grid 1/128) of the local levels with Λp < 0 for some 0 < p <= s·c.
    The bisection runs on grid estimates; the chosen scale is then certified (stepping down on failure)."""
    t0 = time.perf_counter()
    base = {n: lv.inner for n, lv in iso_q.items()}
    est_ctx = replace(ctx, ledger=Ledger(NumericVerifier(40_000)))

    def est_ok(s):
        key = Fraction(s).limit_denominator(1 << 20)
        return chain_mod.network_local(est_ctx, _scaled(base, key * (1 + ESTIMATE_MARGIN))).ok

    s_est = bisect_uniform(est_ok, 0.0, 1.0, float(SCALE_STEP))
    s = Fraction(s_est).limit_denominator(1 << 20) if s_est is not None else SCALE_STEP
    tried = []
    while s > 0 and len(tried) < 8:
        r = chain_mod.network_local(ctx, _scaled(base, s))
        tried.append(s)
        if r.ok:
            return StepRecord("local", True, r.p, s, time.perf_counter() - t0,
                              {"c": r.c, "p": r.p, "lambda": r.lam, "r_self": r.r_self,
                               "r_pair": {f"{t}.{s_}": v for (t, s_), v in r.r_pair.items()}, "entries": r.entries,
                               "tried": tried})
        s = s - SCALE_STEP if s > 2 * SCALE_STEP else s / 2
    return StepRecord("local", False, None, None, time.perf_counter() - t0,
                      {"reason": "no scale gave Λp < 0", "tried": tried})


def reach_step(ctx, kind: str, iso_outer: dict[str, Fraction], target: dict[str, Fraction], search: str,
               step_name: str) -> tuple[StepRecord, StepRecord | None]:
    """Uniform search (paper) and, if asked, per-subsystem levels; both certified."""
    t0 = time.perf_counter()
    est = ChainEstimator(ctx, kind)
    names = list(iso_outer)

    def est_ok(levels):
        return est.chain(levels, target)[0]

    s_est = bisect_uniform(lambda s: est_ok(_scaled(iso_outer, Fraction(s))), 0.0, 1.0, float(SCALE_STEP))
    uniform = None
    s = Fraction(s_est).limit_denominator(1 << 20) if s_est is not None else SCALE_STEP * 8
    for attempt in range(6):
        if s <= 0:
            break
        res = chain_mod.chain(ctx, kind, _scaled(iso_outer, s), target, guide=est)
        if res.ok:
            uniform = StepRecord(step_name, True, res.start, s, time.perf_counter() - t0, {"chain": res})
            break
        # step back by doubling decrements (1, 2, 4, ... grid steps): estimates can be far off
        decrement = SCALE_STEP * (1 << attempt)
        s = s - decrement if s > 2 * decrement else s / 2
    if uniform is None:
        uniform = StepRecord(step_name, False, None, None, time.perf_counter() - t0,
                             {"reason": "no certified uniform scale"})
    if search == "uniform":
        return uniform, None
    # Per-subsystem: raise each start level on its own (coordinate ascent on estimates), then certify.
    t1 = time.perf_counter()
    base_s = uniform.scale if uniform.ok else Fraction(0)
    factors = {n: base_s for n in names}
    for _sweep in range(2):
        for n in names:
            def ok_n(f, n=n):
                trial = dict(factors)
                trial[n] = Fraction(f).limit_denominator(1 << 20)
                return est_ok({m: trial[m] * iso_outer[m] for m in names})
            lo = float(factors[n])
            f = bisect_uniform(ok_n, lo, 1.0, float(SCALE_STEP) / 2)
            if f is not None and f > lo:
                # back off from the estimated edge: right at it the certified run rarely closes
                factors[n] = factors[n] + (Fraction(f).limit_denominator(1 << 20) - factors[n]) * ASCENT_BACKOFF
    best = None
    for _attempt in range(3):
        start = {n: factors[n] * iso_outer[n] for n in names}
        if all(factors[n] <= base_s for n in names):
            break
        res = chain_mod.chain(ctx, kind, start, target, guide=est)
        if res.ok:
            best = StepRecord(step_name, True, res.start, None, time.perf_counter() - t1,
                              {"chain": res, "factors": factors})
            break
        # step back: shrink the factors that were raised, most where the chain failed
        for n in names:
            if factors[n] > base_s:
                shrink = Fraction(1, 4) if n == res.failed_at else Fraction(1, 2)
                factors[n] = base_s + (factors[n] - base_s) * shrink
    if best is None:
        best = StepRecord(step_name + "/per_subsystem", uniform.ok, uniform.levels, None, time.perf_counter() - t1,
                          {"chain": uniform.detail.get("chain"), "factors": {n: base_s for n in names},
                           "note": "per-subsystem search found nothing beyond the uniform scale"})
    else:
        best.name = step_name + "/per_subsystem"
    if search == "per_subsystem":
        return best, None
    return uniform, best


def neural_targets(ctx, kind: str, quad_levels: dict[str, Fraction]) -> dict[str, Fraction] | None:
    """Largest level t_i with {V_i <= t_i} ⊂ {xᵀP_i x <= quad_level_i} (inside Step 2's set)."""
    out = {}
    for n, lv in quad_levels.items():
        cand = ctx.candidates[kind][n]
        syms = ctx.der.subsystems[n].symbols
        q = query(f"level.{kind}_in_step2.{n}", "neural_incl", syms, box_of(ctx.ir, n, syms),
                  [Constraint(ctx.candidates["quadratic"][n].V, lv, None)], -cand.V, cand.functions,
                  ctx.origin(n), {"subsystem": n, "quadratic_level": lv})
        e = ctx.ledger.sup(q, ctx.level_tol)
        if e.answer == "EMPTY":
            out[n] = Fraction(10 ** 9)
        elif e.answer == "BOUNDED":
            out[n] = below(-Fraction(e.bound))
        else:
            return None
    return out
