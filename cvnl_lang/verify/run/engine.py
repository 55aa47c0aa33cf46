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

from cvnl_lang.verify.steps import chain as chain_mod
from cvnl_lang.verify.steps.local import network_local
from cvnl_lang.verify.steps.local_weighted import network_local_weighted
from cvnl_lang.verify.steps.estimate import ChainEstimator, bisect_uniform
from cvnl_lang.verify.answers.ledger import Ledger
from cvnl_lang.verify.contract import Answer
from cvnl_lang.verify.verifiers.numeric import NumericVerifier
from cvnl_lang.verify.steps.isolated import IsolatedLevels, below, learned_isolated, quadratic_isolated
from cvnl_lang.compiler.passes import queries as Q
from cvnl_lang.compiler.obligation import Constraint, Obligation
from cvnl_lang.verify.answers.twins import canonical_key

SCALE_STEP = Fraction(1, 128)
# estimates are taken this much beyond the scale being tried (grid sups undershoot true sups)
ESTIMATE_MARGIN = Fraction(1, 50)
# per-subsystem search (water-filling on robust estimates): the couplings may use at most
# (1 - ROBUST) of a subsystem's own decrease; factors start no lower than BASE_FLOOR x the uniform
# scale and rise by steps from RAISE_FIRST down to RAISE_LAST, within MAX_EVALUATIONS estimates
# (a small margin: the grid estimates the search runs on undershoot true sups, and a chain planned
# with no margin needs extra certified iterations; a large one leaves area unclaimed)
ROBUST = 0.02
# uniform search: after a certified scale, try this many grid steps above it
UNIFORM_CLIMB = 1
BASE_FLOOR = Fraction(3, 4)
RAISE_FIRST = Fraction(1, 16)
RAISE_LAST = Fraction(1, 512)
MAX_EVALUATIONS = 200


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
    # source boxes bound coordinates (magnitudes ~1-5) to 1e-3: the coupling gains they feed move by
    # ~1e-4 relative, below what the levels resolve, so a tighter tolerance buys nothing
    box_tol: float = 1e-3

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
    """Each subsystem's certificates, the subsystems side by side (their queries are independent)."""
    names = [n.name for n in ctx.ir.subsystems]

    def one(name):
        quad = quadratic_isolated(ctx, name)
        return {"quadratic": quad, **{k: learned_isolated(ctx, name, k, quad) for k in kinds if k != "quadratic"}}

    order = _twins_last(ctx, names, kinds)
    per = dict(zip(order, ctx.ledger.map_threads(one, order)))
    return {k: {n: per[n][k] for n in names} for k in ["quadratic"] + [k for k in kinds if k != "quadratic"]}


def _twins_last(ctx, names: list[str], kinds: list[str]) -> list[str]:
    """``names`` with every subsystem identical to an earlier one (same dynamics, box and
    candidates up to names) moved to the end: its queries are then renamed answers of its twin's
    (ledger twins), instead of waiting, side by side, for the twin's to finish."""
    first, later, seen = [], [], set()
    for n in names:
        d = ctx.der.subsystems[n]
        cands = [ctx.candidates[k][n] for k in kinds if n in ctx.candidates.get(k, {})]
        exprs = list(d.f) + [c.V for c in cands]
        functions = {name: fn for c in cands for name, fn in c.functions.items()}
        sig = canonical_key(Obligation(f"subsystem.{n}", "box", tuple(d.symbols), Q.box_of(ctx.ir, n, d.symbols),
                                       tuple(Constraint(e) for e in exprs), 0, None,
                                       functions=functions))
        (later if sig is not None and sig in seen else first).append(n)
        seen.add(sig)
    return first + later


def reused_levels(previous: dict | None, cap: dict[str, Fraction]) -> dict[str, Fraction] | None:
    """A previous run's levels, each capped by this run's isolated level (an edited subsystem's
    set may have shrunk); None when the previous run does not cover exactly these subsystems."""
    if not previous or set(previous) != set(cap):
        return None
    return {n: min(Fraction(previous[n]), cap[n]) for n in cap}


def _local_record(r, scale, wall_s: float, **extra) -> StepRecord:
    """The Step-1 record of a network_local result (certified, or the last one tried)."""
    detail = {"c": r.c, "p": r.p, "lambda": r.lam, "r_self": r.r_self,
              "r_pair": {f"{t}.{s}": v for (t, s), v in r.r_pair.items()}, "entries": r.entries,
              "bounds": r.bounds, "gain_form": r.form, **extra}
    if r.form == "weighted":
        detail.update({"p_w": r.p_w, "decay": r.decay, "r_own": {f"{t}.{s}": v for (t, s), v in r.r_own.items()}})
    return StepRecord("local", r.ok, r.p, scale, wall_s, detail)


# Step 1's gain bounds: the paper's (Proposition 1 as published) or the P-weighted ones
# (local_weighted.py); "both": the paper's, and the weighted ones where those are not certified.
# (the choices a model may give are the front end's: semantics/strategy.py LOCAL_GAINS)
DEFAULT_LOCAL_GAINS = "both"


def _local_fn(form: str):
    if form == "weighted":
        return network_local_weighted
    return network_local


def step1(ctx, iso_q: dict[str, IsolatedLevels], previous: dict | None = None, form: str | None = None) -> StepRecord:
    """Step 1 with the gain form ``form`` (default: the model's ``local_gains``, else both)."""
    form = form or ctx.ir.strategy.options.get("local_gains", DEFAULT_LOCAL_GAINS)
    if form != "both":
        return _step1(ctx, iso_q, previous, form)
    t0 = time.perf_counter()
    # the paper's form first: where it certifies, its smaller local set costs fewer boxes and the
    # reach chain reaches the same region (vdp10 and the scale networks); the weighted form where
    # it does not (lightly damped or tightly coupled networks)
    records = []
    for f in ("paper", "weighted"):
        records.append(_step1(ctx, iso_q, previous, f))
        if records[-1].ok:
            break
    best = records[-1]
    best.detail["forms_tried"] = {r.detail.get("gain_form"): bool(r.ok) for r in records}
    best.wall_s = time.perf_counter() - t0
    return best


def _estimated_local(ctx, iso_q, form: str) -> Fraction | None:
    """The largest scale (grid 1/128) whose grid estimate gives Λp < 0, or None."""
    network_local = _local_fn(form)
    base = {n: lv.inner for n, lv in iso_q.items()}
    est_ctx = replace(ctx, ledger=Ledger(NumericVerifier(40_000), twins=False))

    def est_ok(s):
        key = Fraction(s).limit_denominator(1 << 20)
        return network_local(est_ctx, _scaled(base, key * (1 + ESTIMATE_MARGIN))).ok

    s_est = bisect_uniform(est_ok, 0.0, 1.0, float(SCALE_STEP))
    return None if s_est is None else Fraction(s_est).limit_denominator(1 << 20)


# the smallest scale a failing Step 1 tries (SCALE_STEP halved seven times); grid estimates of the
# gain bounds are below the certified ones (a grid's maximum is at most the sup), so where the
# estimate fails at this scale no certified attempt can succeed
ORIGIN_SCALE = SCALE_STEP / 128


def _hopeless_at_origin(ctx, iso_q, form: str) -> dict | None:
    """When even the smallest scale's estimate has no p with Λp < 0: the failed record's detail
    (the estimated Λ, for the diagnostic), else None. Saves the certified attempts that must fail
    (a strongly coupled network spent a minute in them)."""
    network_local = _local_fn(form)
    base = {n: lv.inner for n, lv in iso_q.items()}
    est_ctx = replace(ctx, ledger=Ledger(NumericVerifier(40_000), twins=False))
    r = network_local(est_ctx, _scaled(base, ORIGIN_SCALE))
    if r.ok:
        return None
    detail = {"reason": "even near the origin the couplings' gain bounds outweigh the decay (grid estimates at "
                        f"{ORIGIN_SCALE} of the local levels): no scale can give Λp < 0", "lambda_estimated": True}
    if r.lam is not None:
        detail.update({"last_lambda": r.lam, "last_c": r.c, "last_names": list(r.c)})
    return detail


def _step1(ctx, iso_q: dict[str, IsolatedLevels], previous: dict | None, form: str) -> StepRecord:
    """Largest uniform scale s (grid 1/128) of the local levels with Λp < 0 for some 0 < p <= s·c.
    The bisection runs on grid estimates; the chosen scale is then certified (stepping down on failure).
    ``previous`` ({"c": levels, "p": p} of an earlier run): tried first, and kept if it still certifies."""
    t0 = time.perf_counter()
    network_local = _local_fn(form)
    base = {n: lv.inner for n, lv in iso_q.items()}
    again = reused_levels((previous or {}).get("c"), base)
    if again is not None and (previous or {}).get("form", "paper") == form:
        r = network_local(ctx, again, p_hint=(previous or {}).get("p"))
        if r.ok:
            return _local_record(r, None, time.perf_counter() - t0, reused=True)
    estimate = _estimated_local(ctx, iso_q, form)
    if estimate is None:
        hopeless = _hopeless_at_origin(ctx, iso_q, form)
        if hopeless is not None:
            return StepRecord("local", False, None, None, time.perf_counter() - t0, {**hopeless, "gain_form": form,
                                                                                     "tried": []})
    s = estimate if estimate is not None else SCALE_STEP
    tried, last = [], None
    while s > 0 and len(tried) < 8:
        r = network_local(ctx, _scaled(base, s))
        tried.append(s)
        if r.ok:
            return _local_record(r, s, time.perf_counter() - t0, tried=tried)
        last = r
        s = s - SCALE_STEP if s > 2 * SCALE_STEP else s / 2
    failed = StepRecord("local", False, None, None, time.perf_counter() - t0,
                        {"reason": "no scale gave Λp < 0", "tried": tried, "gain_form": form})
    if last is not None and last.lam is not None:
        failed.detail.update({"last_lambda": last.lam, "last_c": last.c, "last_names": list(last.c)})
    return failed


def reach_step(ctx, kind: str, iso_outer: dict[str, Fraction], target: dict[str, Fraction], search: str,
               step_name: str, previous: dict | None = None) -> tuple[StepRecord, StepRecord | None]:
    """Uniform search (paper) and, if asked, per-subsystem levels; both certified.
    ``previous`` ({"levels": an earlier run's start levels, "fail_fast": its chain's mode}): tried
    first, in the same mode; if the chain still closes from them, no search runs, so an edit
    re-decides only the queries whose content it changed."""
    t0 = time.perf_counter()
    est = ChainEstimator(ctx, kind)
    again = reused_levels((previous or {}).get("levels"), iso_outer)
    if again is not None:
        res = chain_mod.chain(ctx, kind, again, target, guide=est, fail_fast=bool(previous.get("fail_fast")))
        if res.ok:
            return StepRecord(step_name + "/reused", True, res.start, None, time.perf_counter() - t0,
                              {"chain": res, "reused": True}), None

    def est_ok(levels):
        return est.chain(levels, target)[0]

    s_est = bisect_uniform(lambda s: est_ok(_scaled(iso_outer, Fraction(s))), 0.0, 1.0, float(SCALE_STEP))
    uniform = None
    failed_chains = []   # what stopped each certified attempt: the report's "held back" (run/guidance.py)
    s = Fraction(s_est).limit_denominator(1 << 20) if s_est is not None else SCALE_STEP * 8
    for attempt in range(6):
        if s <= 0:
            break
        res = chain_mod.chain(ctx, kind, _scaled(iso_outer, s), target, guide=est)
        if not res.ok:
            failed_chains.append({"scale": float(s), "failed_at": res.failed_at, "reason": res.reason})
        if res.ok:
            # the estimate errs on the safe side: climb the grid while the certified chain still closes
            for _up in range(UNIFORM_CLIMB):
                if s + SCALE_STEP > 1:
                    break
                higher = chain_mod.chain(ctx, kind, _scaled(iso_outer, s + SCALE_STEP), target, guide=est,
                                         fail_fast=True)
                if not higher.ok:
                    break
                s, res = s + SCALE_STEP, higher
            uniform = StepRecord(step_name, True, res.start, s, time.perf_counter() - t0, {"chain": res})
            break
        # step back by doubling decrements (1, 2, 4, ... grid steps): estimates can be far off
        decrement = SCALE_STEP * (1 << attempt)
        s = s - decrement if s > 2 * decrement else s / 2
    if uniform is None:
        uniform = StepRecord(step_name, False, None, None, time.perf_counter() - t0,
                             {"reason": "no certified uniform scale", "failed_chains": failed_chains})
    if search == "uniform":
        return uniform, None
    best = per_subsystem_search(ctx, kind, est, iso_outer, target, uniform, step_name)
    if search == "per_subsystem":
        return best, None
    return uniform, best


def per_subsystem_search(ctx, kind: str, est, iso_outer: dict, target: dict, uniform: StepRecord,
                         step_name: str) -> StepRecord:
    """Per-subsystem start levels, as fractions f_i of the isolated levels, that maximise the area.

    On robust estimates (the couplings may use at most (1 - ROBUST) of each subsystem's own decrease,
    so that the certified run, whose enclosures are looser than a grid, still closes) the factors
    start a little below the uniform scale and rise by water-filling: in each round every subsystem,
    the one gaining most area first, rises by its own step, which halves when a rise fails. The
    result is then certified; a failure lowers the raises of the failing subsystem and its sources."""
    t1 = time.perf_counter()
    names = list(iso_outer)
    base_s = uniform.scale if uniform.ok else Fraction(0)
    sources = {n: {s for (t, s) in ctx.der.couplings if t == n} for n in names}

    def levels(factors):
        return {n: factors[n] * iso_outer[n] for n in names}

    def ok(factors):
        return est.chain(levels(factors), target, robust=ROBUST)[0]

    floor = base_s * BASE_FLOOR
    f0 = base_s
    while f0 > floor and not ok({n: f0 for n in names}):
        f0 -= SCALE_STEP / 2
    # no subsystem starts below its target (Step 1's set for quadratics): a region must contain the
    # local set (run/region.py), so factors below it would be searched for nothing
    least = {n: min(Fraction(1), target[n] / iso_outer[n]) if iso_outer[n] > 0 else Fraction(0) for n in names}
    factors = {n: max(f0, floor, least[n]) for n in names}
    steps = {n: RAISE_FIRST for n in names}
    evaluations = 0
    held: dict = {}     # subsystem -> who did not contract when its last raise failed (estimates)

    def raised(n):
        return min(Fraction(1), factors[n] + steps[n])

    def gain(n):
        return est.area(n, raised(n) * iso_outer[n]) - est.area(n, factors[n] * iso_outer[n])

    while any(steps[n] >= RAISE_LAST for n in names) and evaluations < MAX_EVALUATIONS:
        for n in sorted((n for n in names if steps[n] >= RAISE_LAST), key=gain, reverse=True):
            hi = raised(n)
            if hi <= factors[n]:
                steps[n] = Fraction(0)
                continue
            evaluations += 1
            if ok({**factors, n: hi}):
                factors[n] = hi
            else:
                steps[n] /= 2
                held[n] = list(getattr(est, "stuck", []))
    best = None
    tried = []
    for _attempt in range(3):
        if all(factors[n] <= base_s for n in names):
            break  # nothing above the uniform answer left to certify
        res = chain_mod.chain(ctx, kind, levels(factors), target, guide=est)
        tried.append({"factors": {n: str(f) for n, f in factors.items()}, "ok": res.ok, "failed_at": res.failed_at,
                      "reason": res.reason})
        if res.ok:
            best = StepRecord(step_name, True, res.start, None, time.perf_counter() - t1,
                              {"chain": res, "factors": dict(factors), "attempts": tried,
                               "estimates": evaluations, "limits": level_limits(factors, held)})
            break
        # step back: halve the raises of the failing subsystem and of its sources (all, if unknown)
        blame = {res.failed_at} | sources[res.failed_at] if res.failed_at else set(names)
        for n in blame:
            factors[n] = max(least[n], f0 + (factors[n] - f0) / 2)
    if best is None:
        best = StepRecord(step_name + "/per_subsystem", uniform.ok, uniform.levels, None, time.perf_counter() - t1,
                          {"chain": uniform.detail.get("chain"), "factors": {n: base_s for n in names},
                           "attempts": tried, "estimates": evaluations,
                           "note": "per-subsystem search found nothing beyond the uniform scale"})
    else:
        best.name = step_name + "/per_subsystem"
    return best


def level_limits(factors: dict, held: dict) -> dict:
    """Per subsystem, what held its level in the search (grid estimates, never a proof): "isolated"
    (it reached its isolated level), "own" (a larger set of its own did not contract under its
    neighbours' inputs), "coupling" (a larger set drove the subsystems in ``into`` past their
    decrease), "stall" (the reach iteration stopped short of the target), "budget" (the search
    stopped before a raise of it failed)."""
    out = {}
    for n, f in factors.items():
        if f >= 1:
            out[n] = {"by": "isolated"}
        elif n not in held:
            out[n] = {"by": "budget"}      # never refused a raise: the search's evaluations ran out
        elif n in held[n]:
            out[n] = {"by": "own", "into": sorted(set(held[n]) - {n})}
        elif held.get(n):
            out[n] = {"by": "coupling", "into": sorted(held[n])}
        else:
            out[n] = {"by": "stall"}
    return out


def neural_targets(ctx, kind: str, quad_levels: dict[str, Fraction]) -> dict[str, Fraction] | None:
    """Largest level t_i with {V_i <= t_i} ⊂ {xᵀP_i x <= quad_level_i} (inside Step 2's set)."""
    names = list(quad_levels)
    queries = []
    for n in names:
        queries.append(Q.level(ctx.ir, ctx.candidates[kind][n], Q.outside(ctx.candidates["quadratic"][n].V, quad_levels[n]),
                               f"{kind}_in_step2", "neural_incl", {"subsystem": n, "quadratic_level": quad_levels[n]}))
    out = {}
    for n, e in zip(names, ctx.ledger.sup_many(queries, ctx.level_tol)):
        if e.answer == Answer.EMPTY:
            out[n] = Fraction(10 ** 9)
        elif e.answer == Answer.BOUNDED:
            out[n] = below(-Fraction(e.bound))
        else:
            return None
    return out
