"""report.md / report.json: a Table-I-like summary of a verification run.

Columns are the model's subsystems in its order, whatever their names. The "area" of a row is
each subsystem's certified measure (report/measure.py): length, area, volume or n-volume by its
dimension; totals add those measures ("total area" only when every subsystem is 2-D)."""
from __future__ import annotations

import json
from pathlib import Path

from cvnl_lang.fsutil import atomic_write_text
from cvnl_lang.report.measure import MeasureBook, measure_name


def _lv(x):
    return None if x is None else float(x)


def _measured_kind(st) -> str:
    kind = "quadratic" if st.name == "local" or "quadratic" in st.name else st.name[6:].split(")")[0]
    return "polynomial" if kind == "sos" else kind


def _ask_measures(ctx, outcome, names) -> MeasureBook:
    """Every measure the rows and the final region need, measured candidate by candidate."""
    book = MeasureBook(ctx)
    for kind, per in outcome.isolated.items():
        if kind in ctx.candidates:
            book.ask(kind, {n: per[n].outer for n in names if per[n].ok})
    for st in outcome.steps:
        kind = _measured_kind(st)
        if st.name == "local" and st.ok:  # P(p) uses the quadratic candidate
            book.ask("quadratic", st.levels)
        elif st.ok and st.levels and kind in ctx.candidates:
            book.ask(kind, st.levels)
    for n, r in outcome.region.items():
        book.ask(r["candidate"], {n: r["level"]})
    book.measure()
    return book


def build_report(ctx, outcome, *, estimates: bool = True, simulation: dict | None = None,
                 network_set=None) -> dict:
    """simulation: trajectories simulated from the run's certificate (``verify.outputs.write``), or None.
    network_set: the network form's set R (report/network_sets.py, read from the certificate), or None.
    R is one set in the whole network's space, not a product of per-subsystem sets: the report's
    "certified" measure of subsystem i is then the slice {x_i : V(x_i, 0) <= c}, and says so."""
    names = [s.name for s in ctx.ir.subsystems]
    book = _ask_measures(ctx, outcome, names)
    rows = []
    for kind, per in outcome.isolated.items():
        outer = {n: per[n].outer for n in names if per[n].ok}
        areas = book.areas(kind, outer) if kind in ctx.candidates else {}
        if kind == "polynomial":
            claimed = {n: _lv(ctx.candidates[kind][n].data.get("claimed_level")) for n in names}
            if any(v is not None for v in claimed.values()):
                rows.append({"step": "SDP claim (polynomial, not a proof)", "scale": None, "levels": claimed,
                             "area": {}, "total_area": None,
                             "wall_s": sum(ctx.candidates[kind][n].data.get("sdp_time_s") or 0 for n in names)})
        rows.append({"step": f"isolated({kind})", "scale": None, "levels": {n: _lv(per[n].outer) for n in names},
                     "inner_levels": {n: _lv(per[n].inner) for n in names},
                     "area": areas, "total_area": sum(areas.values()) if areas else None,
                     "wall_s": outcome.timings.get("isolated")})
    for st in outcome.steps:
        kind = _measured_kind(st)
        areas = book.areas(kind, st.levels) if (st.ok and st.levels and kind in ctx.candidates) else {}
        if st.name == "local" and st.ok:  # P(p) uses the quadratic candidate
            areas = book.areas("quadratic", st.levels)
        rows.append({"step": st.name, "ok": st.ok, "scale": _lv(st.scale),
                     "levels": {n: _lv(v) for n, v in (st.levels or {}).items()},
                     "area": areas, "total_area": sum(areas.values()) if areas else 0.0,
                     "wall_s": st.wall_s, "chosen": bool(st.detail.get("chosen")),
                     "iterations": len(st.detail["chain"].levels) - 1 if st.detail.get("chain") else None,
                     "reason": st.detail.get("reason"), "rejected": st.detail.get("rejected")})
    final = {n: {"candidate": r["candidate"], "level": _lv(r["level"])} for n, r in outcome.region.items()}
    final_measures = {}
    for n, r in outcome.region.items():
        final_measures.update(book.table(r["candidate"], {n: r["level"]}))
    final_area = {n: m.value for n, m in final_measures.items()}
    network_form = None
    if network_set is not None:
        from cvnl_lang.report.network_sets import network_figures
        network_form = network_figures(network_set)
        network_form["wall_s"] = outcome.timings.get("network")
        rows.append({"step": "network form", "ok": True, "scale": None, "levels": {}, "area": {},
                     "total_area": None, "wall_s": network_form["wall_s"], "network_level": network_form["level"]})
        final_area = {n: sl["measure"] for n, sl in network_form["slices"].items()}
    dims = {s.name: len(s.states) for s in ctx.ir.subsystems}
    level_limits = {} if network_set is not None else _level_limits(outcome)
    rep = {"network": ctx.ir.network, "level_limits": level_limits, "result": outcome.result, "subsystems": names, "dimensions": dims,
            "total_label": total_label(dims.values()), "rows": rows, "final": final,
            "final_area": final_area, "final_total_area": sum(final_area.values()),
            "final_measures": {n: m.to_json() for n, m in final_measures.items()},
            "timings": outcome.timings, "wall_s": outcome.wall_s, "notes": outcome.notes,
            "queries": len(outcome.ledger.entries), "memo_hits": outcome.ledger.hits,
            "decided": len(outcome.ledger.decided), "from_cache": outcome.ledger.cached,
            "twinned": outcome.ledger.twinned,
            "decided_ids": sorted({e.id for e in outcome.ledger.decided}),
            "reason": getattr(outcome, "reason", None), "negligible": dict(getattr(outcome, "negligible", {}) or {}),
            "guidance": outcome.guidance.to_json() if getattr(outcome, "guidance", None) is not None else None,
            "form": "network" if network_form else "product"}
    if network_form:
        # "network" is the network's name (as in certificate.json): the form's figures sit beside it
        rep["network_form"] = network_form
    from cvnl_lang.report.plots import plot_notes
    rep["plot_notes"] = plot_notes(outcome, network=network_form is not None)
    est = truth_estimates(ctx, final_area) if estimates else \
        {"estimate": True, "error": "skipped (--no-estimates)", "subsystems": {}, "total": {}}
    from cvnl_lang.report.truth import public
    rep["truth_estimates"] = public(est)
    rep["_truth_masks"] = est.get("_masks", {})  # for the plots; keys starting "_" stay out of report.json
    if simulation is not None:
        rep["simulation"] = {"estimate": True, **simulation}
    return rep


def truth_estimates(ctx, final_area: dict) -> dict:
    """Simulation estimates beside the certificate (report/truth.py); a failure is a note."""
    from cvnl_lang.report.truth import estimate
    try:
        return estimate(ctx, final_area)
    except Exception as e:  # noqa: BLE001 - estimates never stop a report
        return {"estimate": True, "error": f"{type(e).__name__}: {e}", "subsystems": {}, "total": {}}


def total_label(dimensions) -> str:
    """What a sum over the subsystems is: a total area only when all are 2-D."""
    kinds = {measure_name(d) for d in dimensions}
    return f"total {kinds.pop()}" if len(kinds) == 1 else "sum of measures"


def _caption(rep: dict, names: list[str]) -> str:
    dims = rep["dimensions"]
    if all(dims[n] == 2 for n in names):
        return ("Levels are V_i levels of each step's candidate; area is that of {x in box : V_i(x) <= level} "
                "on a 1001 x 2201 grid (the measure of the reference table).")
    parts = ", ".join(f"{n}: {measure_name(dims[n])}" for n in names)
    return ("Levels are V_i levels of each step's candidate. The certified measure of {x in box : V_i(x) <= level} "
            f"is its length, area, volume or n-volume by the subsystem's dimension ({parts}); "
            f"the {rep['total_label']} adds them as numbers. 2-D areas are counted on a 1001 x 2201 grid "
            "(the measure of the reference table); the final table says how each other measure was obtained.")


def render_markdown(rep: dict) -> str:
    names = rep["subsystems"]
    label = rep["total_label"]
    out = [f"# cvnl verification report: {rep['network']}", "", _result_headline(rep), ""]
    net = rep.get("network_form")
    if net:  # R is not a product of per-subsystem sets: what is added are its slices, and it says so
        dim = sum(rep["dimensions"].values())
        kinds = "slice areas" if label == "total area" else "slice measures"
        head = (f"Certified set (network form): R = {{x in D : V(x) <= c}}, c = {net['level']:.6g}, one set in the "
                f"whole network's {dim}-dimensional space (not a product of per-subsystem sets); {kinds} of R through "
                f"the origin of the other subsystems, added: **{net['slice_total']:.2f}**")
    else:
        summary = "Sum of certified measures" if label == "sum of measures" else "Total certified " + label.split()[-1]
        head = f"{summary} (interconnected, final): **{rep['final_total_area']:.2f}**"
    out.append(f"{head}; "
               f"wall time of the verification steps {rep['wall_s']:.1f} s (Step 0 to the last step, with any checks "
               "of other settings; loading the model and writing this report, the plots and the files come on top: "
               "the command line prints the whole); "
               f"{rep['queries']} verifier queries ({rep['memo_hits']} memo hits, "
               f"{rep['from_cache']} from the answer cache, {rep.get('twinned', 0)} renamed from an identical "
               f"subsystem's, {rep['decided']} decided in this run).")
    out.append("")
    out.append(f"| step | ok | scale | {label} | wall (s) | " + " | ".join(names) + " |")
    out.append("|---|---|---|---|---|" + "---|" * len(names))
    for r in rep["rows"]:
        lv = " | ".join("–" if r["levels"].get(n) is None else f"{r['levels'][n]:.4g}" for n in names)
        scale = "–" if r.get("scale") is None else f"{r['scale']:.4g}"
        area = "–" if r.get("total_area") is None else f"{r['total_area']:.2f}"
        wall = "–" if r.get("wall_s") is None else f"{r['wall_s']:.1f}"
        ok = {True: "yes", False: "no", None: ""}[r.get("ok", True)]
        name = r["step"] + (" (chosen)" if r.get("chosen") else "") + \
            (f" (not used: {r['rejected']})" if r.get("rejected") else "") + \
            (f" (V = Σ S_i + Σ U_e <= c = {r['network_level']:.4g}; no per-subsystem region)"
             if r.get("network_level") is not None else "")
        out.append(f"| {name} | {ok} | {scale} | {area} | {wall} | {lv} |")
    out += ["", _caption(rep, names) + (" The network form's row has no area or per-subsystem levels: its "
                                         "certified set is one sublevel set of V in the whole network's space "
                                         "(next section)." if net else ""), ""]
    out += _network_section(rep, names) if net else _final_table(rep, names) + _limit_lines(rep, names)
    if rep.get("truth_estimates"):
        out += [""] + _truth_table(rep, names)
    if rep.get("simulation"):
        out += [""] + _simulation_lines(rep["simulation"])
    if rep.get("faults"):
        from cvnl_lang.report.cct import fault_lines
        out += [""] + fault_lines(rep["faults"])
    if rep.get("guidance"):
        out += [""] + _guidance_lines(rep["guidance"])
    if rep.get("plot_notes"):
        out += ["", "Plots (plots/, when drawn): " + "; ".join(rep["plot_notes"]) + "."]
    if rep["notes"]:
        out += ["", "Notes:"] + [f"- {n}" for n in rep["notes"]]
    return "\n".join(out) + "\n"


def _result_headline(rep: dict) -> str:
    """**Result: certified**, with the reason of any other result and the subsystems whose
    certified set is negligible (run/region.py)."""
    from cvnl_lang.verify.run.region import NEGLIGIBLE_SHARE, negligible_text
    line = f"**Result: {rep['result']}**"
    if rep["result"] != "certified" and rep.get("reason"):
        line += f": {rep['reason']}"
    elif rep["result"] == "certified" and rep.get("negligible"):
        what = ("the slice {x_i : V(x_i, 0) <= c} of the network set, every other subsystem at its origin"
                if rep.get("network_form") else "the certified measure of {x in box : V_i(x) <= level_i}")
        line += (f", but **negligible**: {negligible_text(rep['negligible'])} of the domain's measure (below "
                 f"{NEGLIGIBLE_SHARE:.0%}; {what} over the measure of the subsystem's box)")
    if rep["result"] == "certified" and rep.get("network_form"):
        line += " (network form)"
    return line


def _limit_text(limit: dict | None, box_scale: str) -> str:
    """What sets the level: the least face bound, split into the subsystem's own storage and what its
    neighbours' edges and storages add there, and what could move it."""
    if not limit:
        return ""
    state = limit["face"].split(".")[0]
    hint = (f"D is the model's whole domain: a wider domain of {limit['subsystem']}.{state} may raise it"
            if box_scale == "1" else
            f"D is {box_scale} of the domain, the largest tried box scale on which every local inequality held "
            "on its grid estimate; a wider domain would not help")
    via = sorted(limit["via"].items(), key=lambda kv: -kv[1])
    parts = f"{limit['own']:.4g} from S_{limit['subsystem']} itself" + (
        " + " + " + ".join(f"{v:.4g} via {j}" for j, v in via[:4]) + (" + …" if len(via) > 4 else "") if via else "")
    return f"; the level is set by {limit['subsystem']}'s face {limit['face']}: {parts} ({hint})"


def _network_section(rep: dict, names: list[str]) -> list[str]:
    """The network form (report/network_sets.py's figures): what is claimed, with which level, box
    and storages, and how R looks in each subsystem's own space."""
    net = rep["network_form"]
    out = ["## Network certificate", "",
           f"Claim: {net['claim']}. V = Σ_i S_i(x_i) + Σ_e U_e(x_a, x_b), D = Π_i D_i.", "",
           f"- level **c = {net['level']:.6g}** (exactly {net['level_exact']}), below V's certified lower bound on "
           "every face of D (least per subsystem: " + ", ".join(f"{n} {v:.6g}" for n, v in net["face_minima"].items())
           + ")" + _limit_text(net.get("level_limit"), str(net.get("box_scale"))),
           f"- cross-term weight ε = {net['epsilon_cross']:.6g} ({net['epsilon_cross_exact']}); "
           f"box D = {net['box_scale']} × the model's domain",
           f"- {net['node_storages']} subsystem storages S_i and {net['edge_storages']} edge storages U_e; "
           f"{net['pieces_proved']} local inequalities proved, each in one subsystem's or one edge's own variables"
           + (f" ({net['pieces_zero']} more are identically zero)" if net["pieces_zero"] else "")
           + (f"; {net['wall_s']:.1f} s" if net.get("wall_s") is not None else ""), "",
           "Storages:", ""]
    out += [f"- S_{n} = `{net['storages'][n]}`" for n in names if n in net["storages"]]
    out += [f"- U_{e['a']},{e['b']} = `{e['storage']}`" for e in net["edge_storage_formulas"]]
    out += ["", "The certified set is R itself, a set in the whole network's space. Each row below is its "
            "slice through the origin of the other subsystems, {x_i in D_i : V(x_i, 0) <= c}: how R looks in "
            "subsystem i's own space. Those slices are the \"certified\" measures of the tables here; a point "
            "of a slice is certified only with every other subsystem at its origin.", "",
            "| subsystem | dim | box D_i | slice measure | measure of | share of D_i |",
            "|---|---|---|---|---|---|"]
    for n in names:
        sl = net["slices"][n]
        box = " × ".join(f"{s} [{lo:g}, {hi:g}]" for s, (lo, hi) in net["boxes"][n].items())
        share = "–" if sl["share"] is None else f"{sl['share']:.1%}"
        out.append(f"| {n} | {sl['dimension']} | {box} | {sl['measure']:.2f} | {measure_name(sl['dimension'])} | "
                   f"{share} |")
    out.append(f"| **{rep['total_label']}** | | | {net['slice_total']:.2f} | | |")
    out += ["", f"Slice measures: {net['slice_method']}."]
    return out


def _guidance_lines(g: dict) -> list[str]:
    """What held a step back and the settings checked to help (run/guidance.py)."""
    out = [f"## What held {g['step']} back, and what would help", ""]
    out += [f"- held back: {h}" for h in g["held_back"]] or ["- held back: not recorded"]
    if g["suggestions"]:
        out += ["", "Settings checked to help (each was run; taking one changes the outcome as stated):", ""]
        out += [f"- {s['setting']}: {s['checked']}" for s in g["suggestions"]]
    else:
        out += ["", "No setting checked here changes the outcome."]
    if g.get("checked_without_effect"):
        out += ["", "Checked without effect (not suggested): " + "; ".join(g["checked_without_effect"]) + "."]
    out += ["", f"These checks took {g['wall_s']:.1f} s."]
    return out


def _level_limits(outcome) -> dict:
    """Per subsystem of the region: what held its level in the per-subsystem search (its grid
    estimates), its level as a share of its isolated level, and whether that isolated level is the
    box's cap (its set would touch the domain box)."""
    out = {}
    for n, r in (outcome.region or {}).items():
        st = next((s for s in outcome.steps if s.name == r.get("step")), None)
        lim = ((st.detail.get("limits") or {}).get(n) if st is not None else None)
        if lim is None and st is not None and st.scale is not None:   # one scale for all (uniform search)
            lim = {"by": "isolated"} if st.scale >= 1 else {"by": "uniform", "scale": float(st.scale)}
        if lim is None:
            continue
        iso = (outcome.isolated.get(r["candidate"]) or {}).get(n)
        share = float(r["level"] / iso.outer) if iso is not None and iso.outer else None
        capped = bool(iso is not None and iso.box_cap is not None and iso.outer is not None and iso.outer >= iso.box_cap)
        out[n] = {**lim, "share_of_isolated": share, "isolated_box_capped": capped}
    return out


def _limit_lines(rep: dict, names: list[str]) -> list[str]:
    limits = rep.get("level_limits") or {}
    if not limits:
        return []
    out = ["", "What holds each level (**estimate**: what the per-subsystem search saw on its grids when a "
           "larger level of that subsystem was tried; the certificate does not rest on it):", ""]
    for n in names:
        lim = limits.get(n)
        if lim is None:
            continue
        share = "" if lim.get("share_of_isolated") is None else f" ({lim['share_of_isolated']:.0%} of its isolated level)"
        by = lim["by"]
        if by == "isolated":
            why = ("its isolated level, which its domain box caps (its set touches the box: a wider domain may "
                   "raise it)" if lim.get("isolated_box_capped") else "its isolated level (its own decrease)")
        elif by == "own":
            why = ("its own decrease: a larger set of it does not contract under its neighbours' inputs"
                   + (f" (nor do {', '.join(lim['into'])})" if lim.get("into") else ""))
        elif by == "coupling":
            them = "it" if len(lim["into"]) == 1 else "them"
            why = f"its coupling into {', '.join(lim['into'])}: a larger set of it drives {them} past {'its' if them == 'it' else 'their'} decrease"
        elif by == "uniform":
            why = (f"the uniform scale {lim['scale']:.4g} of every isolated level, which the weakest subsystem "
                   "sets (level_search = per_subsystem or both searches each level on its own)")
        elif by == "stall":
            why = "the reach iteration: it stops short of the local set"
        else:
            why = "the search's budget: it stopped before a larger level failed"
        out.append(f"- {n}{share}: {why}")
    return out


def _final_table(rep: dict, names: list[str]) -> list[str]:
    planar = all(rep["dimensions"][n] == 2 for n in names)  # the reference table's layout
    if planar:
        out = ["| subsystem | candidate | level | area |", "|---|---|---|---|"]
    else:
        out = ["| subsystem | dim | candidate | level | certified measure | measure of | how |",
               "|---|---|---|---|---|---|---|"]
    for n in names:
        f = rep["final"].get(n, {"candidate": "–", "level": None})
        level = "–" if f["level"] is None else format(f["level"], ".6g")
        m = rep["final_measures"].get(n)
        value = f"{rep['final_area'].get(n, 0.0):.2f}"
        if planar:
            out.append(f"| {n} | {f['candidate']} | {level} | {value} |")
            continue
        if m is not None and m["stderr"] is not None:
            value += f" ± {m['stderr']:.2g}"
        dim = rep["dimensions"][n]
        out.append(f"| {n} | {dim} | {f['candidate']} | {level} | {value} | {measure_name(dim)} | "
                   f"{m['method'] if m else '–'} |")
    return out


def _num(v, fmt=".2f") -> str:
    return "–" if v is None else format(v, fmt)


def _truth_table(rep: dict, names: list[str]) -> list[str]:
    """How far from the truth: simulation estimates (report/truth.py), never certified."""
    te = rep["truth_estimates"]
    out = ["## How far from the truth (**estimate**, by simulation, not certified)", ""]
    if te.get("error"):
        return out + [f"No estimate: {te['error']}."]
    certified = "certified (slice of R)" if rep.get("network_form") else "certified"
    out += [f"| subsystem | measure | {certified} | true isolated ROA (**estimate**) | certified / true | "
            "compositional limit (**estimate**) | certified / limit |", "|---|---|---|---|---|---|---|"]
    notes, grids = [], set()
    # a network-form slice is not a factor of a product certificate: its ratio to the product limit says nothing
    over_limit = (lambda v: "–") if rep.get("network_form") else (lambda v: _num(v, ".1%"))
    for n in names:
        r = te["subsystems"].get(n)
        if r is None:
            continue
        iso, lim = r.get("isolated"), r.get("limit")
        if iso:
            grids.add(f"{r['dimension']}-D: isolated {iso['grid']}" + (f", limit {lim['grid']}" if lim else ""))
        out.append(f"| {n} | {measure_name(r['dimension'])} | {r['certified']:.2f} | "
                   f"{_num(iso and iso['value'])} | {_num(r['certified_over_isolated'], '.1%')} | "
                   f"{_num(lim and lim['value'])} | {over_limit(r['certified_over_limit'])} |")
        notes += [f"{n}: {m}" for m in r.get("notes", [])]
    t = te["total"]
    out.append(f"| **{rep['total_label']}** | | {t['certified']:.2f} | {_num(t['isolated'])} | "
               f"{_num(t['certified_over_isolated'], '.1%')} | {_num(t['limit'])} | "
               f"{over_limit(t['certified_over_limit'])} |")
    out += ["", f"Estimates, not part of the certificate (grid nodes: {'; '.join(sorted(grids)) or '–'}; "
            f"{te['wall_s']:.1f} s). True isolated ROA: {te['method']}. Compositional limit (the largest "
            f"product set a certificate of this kind could reach, approximately): {te['limit_method']}. "
            "A total is given only when every subsystem has an estimate."
            + (" Network form: \"certified\" is each subsystem's slice of R through the origin of the others; "
               "the compositional limit is that of product certificates, which the network form is not bound by "
               "(so no ratio is given)."
               if rep.get("network_form") else "")]
    if notes:
        out += [""] + [f"- {m}" for m in notes]
    return out


def _simulation_lines(sim: dict) -> list[str]:
    out = ["## Trajectories (**estimate**, by simulation, not certified)", ""]
    if sim.get("error"):
        return out + [f"No simulation: {sim['error']}."]
    if sim.get("form") == "network":  # one set of the whole network's space, and its rim within D
        out.append(f"- from the certified set R = {{x in D : V(x) <= c}} (draws in the whole network's space): "
                   f"**{sim['inside_converged']}/{sim['inside']}** converged (every one must)")
        out.append(f"- from just outside it ({sim['outside_rule']}): **{sim['outside_converged']}/{sim['outside']}** "
                   "converged: the larger the share, the more the certificate leaves unclaimed")
    else:
        out.append(f"- from the certified set: **{sim['inside_converged']}/{sim['inside']}** converged "
                   "(every one must)")
        out.append(f"- from just outside it ({{V_i <= {sim['outside_factor']:g} level_i}} with at least one subsystem "
                   f"outside its set): **{sim['outside_converged']}/{sim['outside']}** converged: the larger the "
                   "share, the more the certificate leaves unclaimed")
    if sim.get("note"):
        out.append(f"- note: {sim['note']}")
    out += ["", f"Whole network integrated by RK4 to T = {sim['T']:g} (seed {sim['seed']}, {sim['wall_s']:.1f} s); "
            "`cvnlc simulate OUT -n N` runs more."]
    return out


def write_report(out_dir: Path, rep: dict) -> None:
    public = {k: v for k, v in rep.items() if not k.startswith("_")}
    atomic_write_text(Path(out_dir) / "report.json", json.dumps(public, indent=1, default=str) + "\n")
    atomic_write_text(Path(out_dir) / "report.md", render_markdown(rep))
