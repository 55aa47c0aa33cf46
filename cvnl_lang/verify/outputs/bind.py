"""Bind a finished run's certified constants into plain paper-form obligations (for SMT-LIB files).

The run record follows ``cvnl_lang.compiler.backends.smtlib.levels`` (``obligations_for_run``).
Inner reach levels come from reach_direct (ineq3) queries, which are never looser than the gain
route (ineq4 + ineq5), so ineq5 (``reach.<S>``) need not hold at those levels: steps are marked
``"route": "direct"`` and no ineq5 file is emitted rather than a claim nobody proved. Gains (ineq4) are emitted with the certified g_ij.
"""
from __future__ import annotations

from fractions import Fraction


def _levels(d):
    return {k: Fraction(v) for k, v in d.items()}


def run_record(outcome) -> dict:
    rec: dict = {}
    for step in outcome.steps:
        det = step.detail or {}
        if step.name == "local" and step.ok:
            r = {n: v for n, v in det["r_self"].items()}
            r.update({k: v for k, v in det["r_pair"].items()})
            rec["local"] = {"levels": _levels(det["c"]), "r": r}
            if det.get("gain_form") == "weighted":
                rec["local"].update({"form": "weighted", "r_own": dict(det["r_own"])})
        elif det.get("chosen") and det.get("chain") is not None:
            ch = det["chain"]
            kind = ch.kind
            iters = [{"v": ch.levels[m], "c": ch.levels[m + 1], "route": "direct",
                      "gains": {f"{t}.{s}": g for (t, s), g in ch.gains[m].items()}}
                     for m in range(len(ch.levels) - 1)]
            rec["quadratic" if kind == "quadratic" else "neural"] = iters
            if kind != "quadratic" and "target" in det:
                q = rec.get("_step2_levels", {})
                rec["neural_incl"] = {n: [det["target"][n], q[n]] for n in det["target"] if n in q}
            if kind == "quadratic":
                rec["_step2_levels"] = dict(ch.start)
    rec.pop("_step2_levels", None)
    return rec


def record_json(outcome, eps) -> dict:
    """bounds.json: the run record with exact rational text for every constant."""
    def conv(x):
        if isinstance(x, Fraction):
            return str(x)
        if isinstance(x, dict):
            return {str(k): conv(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [conv(v) for v in x]
        return x
    return conv({"eps": str(Fraction(eps)), **run_record(outcome)})
