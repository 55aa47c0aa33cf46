"""Simulated critical clearing times, beside the certified bounds (an estimate, never a proof).

From the operating point the fault-on system runs for a clearing time t_c; then the post-fault
system takes over. The simulated CCT is the first t_c on a grid after which the post-fault
trajectory no longer converges (plain RK4, as `cvnlc simulate`; a trajectory that enters the
certified set R counts as converged from then on, R being a certified region of attraction). The fault-on trajectory is
integrated once; the post-fault system runs from every 20th of its grid points as one batch, then
from each point of the window before the first that fails (it assumes, as every CCT does, that a
later clearing is no better than an earlier one).
"""
from __future__ import annotations

import time

import numpy as np

FAULT_DT = 1e-3        # s: the fault-on step and the clearing-time grid
HORIZON_S = 3.0        # the longest clearing time tried
POST_T = 40.0
COARSE = 20            # clearing times per coarse step (20 ms)


def region_test(network, post_ir):
    """A test of points (rows in the post-fault model's state order) for R = {x in D : V(x) <= c},
    0.1% inside its level; None when the network's storages cannot be evaluated here."""
    import sympy as sp
    from cvnl_lang.verify.simulate import network_field
    from cvnl_lang.verify.steps.fault_enclosure import network_V
    try:
        syms, _ = network_field(post_ir)
        V = sp.lambdify(syms, network_V(network), "numpy")
        box = {x: r for per in network.attempt.boxes.values() for x, r in per.items()}
        lo = np.array([float(box[x][0]) for x in syms])
        hi = np.array([float(box[x][1]) for x in syms])
    except (AttributeError, KeyError, TypeError, ValueError):
        return None
    level = 0.999 * float(network.level)

    def inside(X):
        ok = np.all((X >= lo) & (X <= hi), axis=1)
        vals = np.asarray(V(*[X[:, k] for k in range(X.shape[1])]), dtype=float)
        return ok & (np.broadcast_to(vals, ok.shape) <= level)
    return inside


def simulated_cct(post_ir, fault_ir, horizon_s: float = HORIZON_S, inside=None) -> dict:
    from cvnl_lang.verify.simulate import integrate, network_field
    t0 = time.perf_counter()
    _, post = network_field(post_ir)
    _, during = network_field(fault_ir)
    steps = int(round(horizon_s / FAULT_DT))
    x = np.zeros((1, sum(len(s.states) for s in post_ir.subsystems)))
    states = [x[0].copy()]
    for _ in range(steps):
        k1 = during(x)
        k2 = during(x + 0.5 * FAULT_DT * k1)
        k3 = during(x + 0.5 * FAULT_DT * k2)
        k4 = during(x + FAULT_DT * k3)
        x = x + FAULT_DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if not np.all(np.isfinite(x)) or np.abs(x).max() > 1e3:
            break
        states.append(x[0].copy())
    X = np.array(states)
    # coarse, then fine: the post-fault system from every COARSE-th clearing time, then from each one in
    # the window before the first coarse failure (a 20th of the trajectories for the same 1 ms answer)
    coarse = np.arange(0, len(X), COARSE)
    converged, _ = integrate(post, X[coarse], T=POST_T, settled=inside)
    lost = np.flatnonzero(~converged)
    if lost.size == 0:
        cct = None
    else:
        hi = coarse[lost[0]]
        window = np.arange(max(0, hi - COARSE + 1), hi + 1)
        fine, _ = integrate(post, X[window], T=POST_T, settled=inside)
        cct = float(window[np.flatnonzero(~fine)[0]] * FAULT_DT)
    return {"cct_simulated_s": cct, "grid_s": FAULT_DT, "horizon_s": horizon_s,
            "note": None if cct is not None else f"every clearing time up to {horizon_s:g} s converged",
            "wall_s": time.perf_counter() - t0}


def fault_rows(run_ir, outcome) -> list[dict]:
    """report.json's ``faults``: per fault, the certified bound, the simulated CCT and their ratio."""
    from cvnl_lang.compiler.ir import SystemIR
    faults = {f["name"]: f for f in run_ir.strategy.options.get("faults") or []}
    rows = []
    network = getattr(outcome, "network", None)
    inside = region_test(network, run_ir) if network is not None and getattr(network, "attempt", None) else None
    for fb in getattr(outcome, "faults", []):
        row = {"name": fb.name, "file": fb.file, "certified": fb.ok,
               "cct_bound_s": None if fb.cct_bound is None else float(fb.cct_bound),
               "sup_total": None if fb.sup_total is None else float(fb.sup_total), "failures": fb.failures,
               "method": fb.method or None,
               "comparison_bound_s": None if fb.comparison is None else float(fb.comparison),
               "enclosure_bound_s": None if fb.enclosure is None or not fb.enclosure.ok
               else float(fb.enclosure.t_bound)}
        if fb.name in faults:
            sim = simulated_cct(run_ir, SystemIR.from_json(faults[fb.name]["model"]), inside=inside)
            row.update(sim)
            if row["cct_bound_s"] is not None and sim["cct_simulated_s"]:
                row["ratio"] = row["cct_bound_s"] / sim["cct_simulated_s"]
        rows.append(row)
    return rows


def fault_lines(rows: list[dict]) -> list[str]:
    out = ["## Critical clearing times", "",
           "| fault | certified bound (s) | by | simulated CCT (s, **estimate**) | bound / simulated |",
           "|---|---|---|---|---|"]
    for r in rows:
        if not r["certified"]:
            bound = "not certified: " + "; ".join(r["failures"][:2])
        elif r["cct_bound_s"] is None:
            bound = "unbounded (V does not grow during the fault)"
        else:
            bound = f"{r['cct_bound_s']:.4f}"
        sim = r.get("cct_simulated_s")
        sim_text = f"{sim:.3f}" if sim is not None else (f"> {r['horizon_s']:g}" if "horizon_s" in r else "–")
        ratio = f"{r['ratio']:.2f}" if r.get("ratio") is not None else "–"
        by = {"enclosure": "validated enclosure", "comparison": "comparison"}.get(r.get("method") or "", "–")
        out.append(f"| {r['name']} | {bound} | {by} | {sim_text} | {ratio} |")
    out += ["", "Certified bounds (a fault from the operating point cleared before the bound leaves the state in "
            "the certified set R). Validated enclosure: boxes that provably hold the fault-on trajectory, step by step "
            "around a float RK4 proposal (the error bound from the proposal's defect and the logarithmic norm of the "
            "fault-on Jacobian in a Lyapunov norm, all in arb balls); the bound is the start of the first step whose "
            "box may leave R. Comparison: t* = Σ_k (v_k − v_{k−1}) / m_k up to the level c, where on {V <= v_k} "
            "V' along the fault-on system is at most μ_k V + C_k, C_k the sum of the certified sups over the local "
            "pieces of the piece minus μ_k times the storage it carries, m_k that rate at the band's midpoint "
            "(`verify { cct_bound = enclosure | comparison | both }`; default enclosure). Simulated CCT: the first "
            "clearing time on a "
            f"{FAULT_DT * 1000:g} ms grid after which a plain RK4 simulation of the post-fault system no longer "
            "converges (an estimate, not a proof)."]
    return out
