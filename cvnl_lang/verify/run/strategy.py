"""Run the strategy of a model end to end and collect everything a certificate needs."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from fractions import Fraction

from cvnl_lang import progress
from cvnl_lang.verify.run import engine, guidance
from cvnl_lang.verify.run import region as region_rules
from cvnl_lang.verify.answers.ledger import Ledger


@dataclass
class Outcome:
    result: str                         # "certified" | "unknown" | "refuted"
    region: dict[str, dict]             # subsystem -> {"candidate", "level"}
    isolated: dict                      # kind -> subsystem -> IsolatedLevels
    steps: list                         # StepRecord list
    ledger: Ledger
    wall_s: float
    timings: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    linearisation: dict | None = None   # after a Step-1 failure: A_net's rightmost eigenvalue (stability/)
    context: object = None              # the engine.Context the steps ran in (the report reads it)
    reason: str | None = None           # why the result is not "certified" (the result line's text)
    negligible: dict = field(default_factory=dict)   # subsystem -> share of its domain (run/region.py)
    guidance: object = None             # run/guidance.Guidance: what held a step back, checked suggestions
    network: object = None              # steps/network.NetworkResult: the network certificate, when it was tried
    faults: list = field(default_factory=list)   # steps/fault.FaultBound per fault-on model (CCT bounds)


def candidate_kinds(steps: tuple[str, ...]) -> list[str]:
    kinds = ["quadratic"]
    for s in steps:
        if s.startswith("reach(") and s.endswith(")"):
            k = s[6:-1]
            k = "polynomial" if k == "sos" else k
            if k not in kinds:
                kinds.append(k)
    return kinds


def previous_levels(certificate: dict | None) -> dict:
    """From an earlier certificate of the same network: {"local": {"c", "p"}, "reach(kind)":
    {"levels": start levels of that kind's best step, "fail_fast": its chain's mode}}; {} when there is
    none. Levels are exact rational strings."""
    if not certificate or certificate.get("result") != "certified":
        return {}
    out = {}
    for step in certificate.get("steps", []):
        name = step.get("name", "")
        if name == "local" and step.get("ok") and step.get("c") and step.get("p"):
            out["local"] = {"c": step["c"], "p": step["p"], "form": step.get("gain_form", "paper")}
        elif name.startswith("reach(") and step.get("ok") and step.get("kind_best") is True and step.get("levels"):
            out[name.split("/")[0]] = {"levels": step["levels"], "fail_fast": step.get("chain_mode") == "fail_fast"}
    return out


def run_strategy(ir, der, candidates: dict, verifier, *, search: str = "both", tol: float = 1e-4,
                 cache_dir=None, on_event=None, previous: dict | None = None) -> Outcome:
    """previous: ``previous_levels`` of an earlier run (incremental mode): its levels are tried
    first and kept where they still certify, so only what an edit changed is decided again."""
    previous = previous or {}
    t_all = time.perf_counter()
    st = ir.strategy
    eps = Fraction(st.margin)
    ledger = Ledger(verifier, tol=tol, cache_dir=cache_dir, on_event=on_event)
    ctx = engine.Context(ir, der, candidates, ledger, eps=eps, margin=eps)
    # a provably unstable linearisation refutes the network before any step (stability/)
    from cvnl_lang.verify.stability import refute_if_unstable
    early = refute_if_unstable(der, [s.name for s in ir.subsystems])
    if early is not None:
        return Outcome("refuted", {}, {}, [], ledger, time.perf_counter() - t_all, {"linearisation": early.wall_s},
                       early.notes, linearisation=early.data, context=ctx, reason=early.notes[0])
    kinds = [k for k in candidate_kinds(st.steps) if k in candidates]
    timings, notes, steps = {}, [], []
    _prefetch_areas(ir, candidates, kinds)

    t = time.perf_counter()
    progress.current().phase(f"Step 0: isolated certificates ({len(ir.subsystems)} subsystems; {', '.join(kinds)})")
    iso = engine.step0(ctx, kinds)
    timings["isolated"] = time.perf_counter() - t
    names = [s.name for s in ir.subsystems]
    bad = [n for n in names if not iso["quadratic"][n].ok]
    notes += guidance.identity_fallback_reasons(ctx)
    if bad:
        notes.append("no isolated quadratic certificate for " + ", ".join(bad))
        return Outcome("unknown", {}, iso, steps, ledger, time.perf_counter() - t_all, timings, notes, context=ctx,
                       reason=notes[-1])

    region = {n: {"candidate": "quadratic", "level": None} for n in names}
    form = st.options.get("certificate", "auto")
    if form == "network":   # asked for: the network form alone
        network = _network_form(ctx, timings, notes)
        if network.ok:
            return _network_outcome(ctx, iso, steps, network, timings, notes, t_all)
        return Outcome("unknown", {}, iso, steps, ledger, time.perf_counter() - t_all, timings, notes, context=ctx,
                       reason=notes[-1], network=network)
    progress.current().phase("Step 1: local stability of the network")
    local = engine.step1(ctx, iso["quadratic"], previous.get("local"))
    steps.append(local)
    timings["local"] = local.wall_s
    if not local.ok:
        notes.append("network local stability could not be certified")
        # refuted when the linearisation is provably unstable, else an explanation of what failed
        from cvnl_lang.verify.stability import diagnose_local_failure
        diagnosis = diagnose_local_failure(der, names, local)
        timings["linearisation"] = diagnosis.wall_s
        notes += diagnosis.notes
        advice = None
        if diagnosis.result != "refuted" and form == "auto":
            network = _network_form(ctx, timings, notes)
            if network.ok:
                return _network_outcome(ctx, iso, steps, network, timings, notes, t_all)
            progress.current().phase("checking which settings would let Step 1 certify")
            advice = guidance.after_local_failure(ctx, local, cache_dir)
            timings["guidance"] = advice.wall_s
            notes += advice.lines()
        return Outcome(diagnosis.result, {}, iso, steps, ledger, time.perf_counter() - t_all, timings, notes,
                       linearisation=diagnosis.data, context=ctx, reason="network local stability could not be "
                       "certified" if diagnosis.result != "refuted" else diagnosis.notes[0], guidance=advice)
    for n in names:
        region[n] = {"candidate": "quadratic", "level": local.levels[n], "step": "local"}

    q_outer = {n: iso["quadratic"][n].outer for n in names}
    progress.current().phase(f"Step 2: reach(quadratic), level search {search}")
    uni, best = engine.reach_step(ctx, "quadratic", q_outer, local.levels, search, "reach(quadratic)",
                                  previous.get("reach(quadratic)"))
    steps += [s for s in (uni, best) if s is not None]
    timings["reach(quadratic)"] = uni.wall_s + (best.wall_s if best else 0.0)
    q_final = _better(ctx, "quadratic", uni, best, local.levels, notes)
    if q_final is None:
        notes.append("quadratic reach did not certify beyond the local set")
        step2_levels = None
    else:
        step2_levels = q_final.levels
        for n in names:
            region[n] = {"candidate": "quadratic", "level": step2_levels[n], "step": q_final.name}

    # (area, step record) of the region so far: a learned kind replaces the quadratic region only
    # where its certified region is larger (a net trained for the isolated subsystem can lose)
    best_learned = None
    if q_final is not None:
        from cvnl_lang.report.area import total_area
        best_learned = (total_area(ctx, "quadratic", q_final.levels), None)
    for kind in kinds[1:]:
        if step2_levels is None:
            break
        iso_k = iso[kind]
        if not all(iso_k[n].ok for n in names):
            notes.append(f"no isolated {kind} certificate for " + ", ".join(n for n in names if not iso_k[n].ok))
            continue
        with ledger.recording() as rec:
            target = engine.neural_targets(ctx, kind, step2_levels)
        if target is None:
            notes.append(f"{kind}: inclusion into the Step-2 set unknown")
            continue
        outer = {n: iso_k[n].outer for n in names}
        t = time.perf_counter()
        progress.current().phase(f"Step 3: reach({kind}), level search {search}")
        uni_k, best_k = engine.reach_step(ctx, kind, outer, target, search, f"reach({kind})",
                                          previous.get(f"reach({kind})"))
        timings[f"reach({kind})"] = time.perf_counter() - t
        steps += [s for s in (uni_k, best_k) if s is not None]
        k_final = _better(ctx, kind, uni_k, best_k, None, notes)
        if k_final is not None:
            k_final.detail["target_entries"] = rec.entries
            k_final.detail["target"] = target
            # with several learned kinds (neural and SOS, as in Table I) the region is the larger one
            from cvnl_lang.report.area import total_area
            area = total_area(ctx, kind, k_final.levels)
            if best_learned is None or area > best_learned[0]:
                if best_learned is not None and best_learned[1] is not None:
                    best_learned[1].detail["chosen"] = False  # its step stays in the report, not the region
                best_learned = (area, k_final)
                for n in names:
                    region[n] = {"candidate": kind, "level": k_final.levels[n], "step": k_final.name}
            else:
                k_final.detail["chosen"] = False
    if st.options.get("faults"):
        notes.append("critical clearing times: not bounded (the bounds rest on the network form's V, and the "
                     "paper's product form certified this network)")
    outcome = Outcome("certified", region, iso, steps, ledger, 0.0, timings, notes, context=ctx)
    _judge_region(outcome, local, q_final is None, [uni, best], cache_dir)
    outcome.wall_s = time.perf_counter() - t_all
    return outcome


def _network_form(ctx, timings: dict, notes: list):
    """The network certificate (steps/network.py), tried when the paper's Step 1 fails: couplings
    that derive from shared potentials cancel in V = Σ S_i + Σ U_e, which no norm bound sees."""
    from cvnl_lang.verify.steps.network import network_step
    progress.current().phase("network certificate: subsystem and edge storages (the couplings' potentials)")
    network = network_step(ctx)
    timings["network"] = network.wall_s
    if not network.ok:
        notes.append("network certificate: not certified: " + "; ".join(network.failures[:3]))
    return network


def _network_outcome(ctx, iso, steps, network, timings, notes, t_all) -> Outcome:
    notes.append(f"network certificate: V = sum of {len(network.structure.nodes)} subsystem and "
                 f"{len(network.structure.edges)} edge storages, level {float(network.level):.6g} "
                 + ("(asked for in the verify block)" if ctx.ir.strategy.options.get("certificate") == "network" else
                    "(the paper's Step 1 comparison failed; this form uses the couplings' shared potentials)"))
    outcome = Outcome("certified", {}, iso, steps, ctx.ledger, time.perf_counter() - t_all, timings, notes,
                      context=ctx, network=network)
    faults = ctx.ir.strategy.options.get("faults") or []
    if faults:
        from cvnl_lang.verify.steps.fault import cct_bounds
        t = time.perf_counter()
        outcome.faults = cct_bounds(ctx, network, faults)
        timings["faults"] = time.perf_counter() - t
        for fb in outcome.faults:
            outcome.notes += fb.failures
        outcome.wall_s = time.perf_counter() - t_all
    outcome.negligible = region_rules.network_negligible(ctx.ir, network)
    if outcome.negligible:
        outcome.notes.append(f"negligible region: {region_rules.negligible_text(outcome.negligible)} of the domain's "
                             f"measure (below {region_rules.NEGLIGIBLE_SHARE:.0%}; the slice of "
                             "{x in D : V(x) <= level} with every other subsystem at its origin)")
    return outcome


def _judge_region(outcome: Outcome, local, reach_failed: bool, reach_records, cache_dir) -> None:
    """Claim the region only when it is one (run/region.py): every level positive, the local set
    contained; else the result is unknown with the reason. A negligible region is said so, and a
    run that certified no more than Step 1's set, or a negligible set, gets checked guidance."""
    ctx, region = outcome.context, outcome.region
    levels = {n: r["level"] for n, r in region.items()}
    same = all(r["candidate"] == "quadratic" for r in region.values())
    why = region_rules.rejection(levels, local.levels, same)
    if why is not None:  # the choice above never makes such a region; a guard, should a search change
        outcome.result, outcome.reason = "unknown", f"no region to claim: {why}"
        outcome.notes.append(outcome.reason)
        outcome.region = {}
        return
    outcome.negligible = region_rules.negligible_shares(ctx, region)
    if outcome.negligible:
        outcome.notes.append(f"negligible region: {region_rules.negligible_text(outcome.negligible)} of the domain's "
                             f"measure (below {region_rules.NEGLIGIBLE_SHARE:.0%}; the measure of "
                             "{x in box : V_i(x) <= level_i} over that of the subsystem's box)")
    if reach_failed or outcome.negligible:
        from cvnl_lang.report.measure import measure_table
        measure = sum(measure_table(ctx, r["candidate"], {n: r["level"]})[n].value for n, r in region.items())
        why = "a negligible region" if outcome.negligible else "reach(quadratic) certified no more than Step 1"
        progress.current().phase("checking which settings would certify a larger region")
        outcome.guidance = guidance.after_small_region(ctx, measure, why, reach_records, cache_dir)
        outcome.timings["guidance"] = outcome.guidance.wall_s
        outcome.notes += outcome.guidance.lines()


def _better(ctx, kind, uni, best, local_levels=None, notes=None):
    """The certified step record whose region is larger (grid area), marked as chosen; or None.
    Only a region may be chosen (run/region.py): every level positive and, for levels of Step 1's
    candidate (``local_levels`` given), the local set contained; a certified record that is not one
    is marked and named in ``notes``."""
    from cvnl_lang.report.area import total_area
    options = []
    for s in (uni, best):
        if s is None or not s.ok or not s.levels:
            continue
        why = region_rules.rejection(s.levels, local_levels, local_levels is not None)
        if why is None:
            options.append(s)
        else:
            s.detail["rejected"] = why
            if notes is not None:
                notes.append(f"{s.name} is not used: {why}")
    if not options:
        return None
    # one option needs no measuring (a 100-subsystem neural run measured 76 grids here for nothing)
    chosen = options[0] if len(options) == 1 else max(options, key=lambda s: total_area(ctx, kind, s.levels))
    chosen.detail["chosen"] = True      # the region uses it (a run with two learned kinds unsets one)
    chosen.detail["kind_best"] = True   # the best certified levels of this kind (plots draw them)
    from cvnl_lang.verify.steps.chain import add_gains
    t = time.perf_counter()
    add_gains(ctx, chosen.detail["chain"])
    chosen.detail["gains_s"] = time.perf_counter() - t
    return chosen


def _prefetch_areas(ir, candidates: dict, kinds: list[str]) -> None:
    """Start computing the learned candidates' area grids (the report's largest cost) in the
    background: they then fill cores the verifier leaves idle."""
    from cvnl_lang.report import area
    area.prefetch([(candidates[k][s.name], s) for k in kinds if k != "quadratic" for s in ir.subsystems
                   if s.name in candidates[k]])
