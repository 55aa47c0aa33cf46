"""certificate.json: a self-contained record of what was certified and on what it rests.

Contents: the lowered model (IR), the result, the certified region (per subsystem: candidate,
level, and the candidate itself — P exactly, the network's exact float64 weights, or the
polynomial's exact terms), every step's levels, Λ, p and gains, and every verifier answer the
region rests on (id, kind, source location, solver, answer, bound, time, leaf count, the
serialised obligation and its leaf certificate for `cvnlc recheck`). Leaf certificates of a run
with an answer cache stay in that cache (``certificate_file``: ``cache/<digest>.json`` beside
certificate.json), so memory and file size stay bounded for large networks; the run directory as
a whole is self-contained.
"""
from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

from cvnl_lang import __version__
from cvnl_lang.fsutil import atomic_write_text

CERT_VERSION = 1


def _f(x):
    return None if x is None else str(Fraction(x))


def _fl(x):
    return None if x is None else float(x)


def candidate_json(cand) -> dict:
    if cand.kind == "quadratic":
        P = cand.data["P"]
        return {"P": [[str(P[i, j]) for j in range(P.shape[1])] for i in range(P.shape[0])],
                "P_float": [[float(P[i, j]) for j in range(P.shape[1])] for i in range(P.shape[0])],
                "P_choice": cand.data.get("choice", "")}
    if cand.kind == "neural":
        nf = next(iter(cand.functions.values()))
        return {"network": {"name": nf.name, "inputs": [s.name for s in nf.inputs], **nf.to_json()}}
    if cand.kind == "polynomial":
        return {"polynomial": {"variables": [s.name.split(".", 1)[1] for s in cand.symbols],
                               "terms": [[str(Fraction(str(c))), list(e)] for c, e in cand.data["terms"]]}}
    return {}


def answer_key(e) -> str:
    """An entry's content digest (the store sets it; computed for an entry made elsewhere)."""
    if e.key is None:
        from cvnl_lang.verify.answers.entry import obligation_key
        e.key = obligation_key(e.obligation)
    return e.key


def entry_json(e, serialize) -> dict:
    d = e.to_json(with_leaves=True)
    if e.obligation is not None:  # the content digest: links the answer to its smt/manifest.json row
        d["key"] = answer_key(e)
    if serialize is not None and e.obligation is not None:
        try:
            d["obligation"] = serialize(e.obligation)
        except Exception as exc:  # an unserialisable obligation must not lose the certificate
            d["obligation_error"] = f"{type(exc).__name__}: {exc}"
    return d


def step_json(step) -> dict:
    d = {"name": step.name, "ok": step.ok, "scale": _f(step.scale), "wall_s": round(step.wall_s, 3),
         "levels": {k: _f(v) for k, v in (step.levels or {}).items()}}
    det = step.detail or {}
    if "lambda" in det and det["lambda"] is not None:
        d["Lambda"] = [[str(x) for x in row] for row in det["lambda"]]
        d["p"] = {k: _f(v) for k, v in (det.get("p") or {}).items()}
        d["c"] = {k: _f(v) for k, v in (det.get("c") or {}).items()}
        d["r_self"] = {k: _f(v) for k, v in det.get("r_self", {}).items()}
        d["r_pair"] = {k: _f(v) for k, v in det.get("r_pair", {}).items()}
        d["bounds"] = {n: {"lam_min_Q": _f(b.lam_min_Q), "lam_min_P": _f(b.lam_min_P), "lam_max_P": _f(b.lam_max_P)}
                       for n, b in det.get("bounds", {}).items()}
        d["gain_form"] = det.get("gain_form", "paper")
        if d["gain_form"] == "weighted":
            d["p_w"] = {k: _f(v) for k, v in (det.get("p_w") or {}).items()}
            d["decay"] = {k: _f(v) for k, v in (det.get("decay") or {}).items()}
            d["r_own"] = {k: _f(v) for k, v in (det.get("r_own") or {}).items()}
        for key in ("forms_tried",):
            if key in det:
                d[key] = det[key]
    ch = det.get("chain")
    if ch is not None:
        d["iterations"] = [{k: _f(v) for k, v in lv.items()} for lv in ch.levels]
        d["gains"] = [{f"{t}.{s}": _f(g) for (t, s), g in gs.items()} for gs in ch.gains]
        d["chain_mode"] = "fail_fast" if ch.fail_fast else "full"
        d["source_boxes"] = [{n: {s.name: [_f(lo), _f(hi)] for s, (lo, hi) in box.items()} for n, box in bx.items()}
                             for bx in ch.boxes]
    if "factors" in det:
        d["factors"] = {k: _f(v) for k, v in det["factors"].items()}
    if "limits" in det:
        d["limits"] = det["limits"]
    if "target" in det:
        d["target"] = {k: _f(v) for k, v in det["target"].items()}
    d["chosen"] = bool(det.get("chosen"))
    d["kind_best"] = bool(det.get("kind_best"))
    for key in ("reason", "note", "rejected"):   # rejected: certified levels that are no region (run/region.py)
        if key in det:
            d[key] = det[key]
    if det.get("failed_chains"):
        d["failed_chains"] = det["failed_chains"]
    return d


def rested_entries(outcome) -> list:
    """The ledger entries the certified region rests on, in order, without duplicates."""
    used = []
    kinds = {r["candidate"] for r in outcome.region.values()}
    for kind in ["quadratic"] + sorted(kinds - {"quadratic"}):  # a fixed order: the certificate is deterministic
        for lv in outcome.isolated.get(kind, {}).values():
            used += lv.entries
    for step in outcome.steps:
        if not step.ok:
            continue
        det = step.detail or {}
        if step.name == "local":
            used += det.get("entries", [])
        if det.get("chosen") and det.get("chain") is not None:
            used += det.get("target_entries", []) + det["chain"].entries
    network = getattr(outcome, "network", None)
    if network is not None and network.ok:   # the network form rests on its own answers alone
        used = list(network.entries) + [e for fb in getattr(outcome, "faults", []) if fb.ok for e in fb.entries]
    seen, out = set(), []
    for e in used:
        if id(e) not in seen:
            seen.add(id(e))
            out.append(e)
    return out


def certificate_entries(outcome) -> list:
    """The answers certificate.json lists: those the region rests on, or every answer when nothing
    was certified (what was tried)."""
    return rested_entries(outcome) if outcome.result == "certified" else outcome.ledger.entries


def build_certificate(ir, candidates, outcome, *, areas: dict | None = None) -> dict:
    try:
        from cvnl_lang.verify.arb import serialize_obligation
    except ImportError:
        serialize_obligation = None
    region = {}
    for n, r in outcome.region.items():
        cand = candidates[r["candidate"]][n]
        region[n] = {"candidate": r["candidate"], "level": _f(r["level"]), "level_float": _fl(r["level"]),
                     "step": r.get("step"), "states": [s.name for s in ir.subsystem(n).states],
                     **candidate_json(cand)}
        if areas and n in areas:
            region[n]["area"] = areas[n]
    isolated = {kind: {n: {"inner": _f(lv.inner), "outer": _f(lv.outer), "ok": lv.ok, "notes": lv.notes}
                       for n, lv in per.items()} for kind, per in outcome.isolated.items()}
    entries = certificate_entries(outcome)
    # every candidate the argument uses (Step 1 and 2 use the quadratic ones whatever the region's kind),
    # so that `cvnlc recheck` can compare each obligation's V with it
    used_kinds = ["quadratic"] + sorted({r["candidate"] for r in outcome.region.values()} - {"quadratic"})
    candidate_data = {k: {n: candidate_json(c) for n, c in candidates[k].items()} for k in used_kinds if k in candidates}
    network = getattr(outcome, "network", None)
    form = {}
    if network is not None and network.ok:
        from cvnl_lang.verify.outputs.network_json import network_json
        form = {"form": "network", "network_certificate": network_json(network)}
        if getattr(outcome, "faults", None):
            from cvnl_lang.verify.outputs.network_json import faults_json
            form["faults"] = faults_json(outcome.faults)
    return {"cvnl_certificate": CERT_VERSION, "compiler_version": __version__, "network": ir.network,
            "result": outcome.result, **form, "region": region, "isolated": isolated, "candidates": candidate_data,
            "steps": [step_json(s) for s in outcome.steps],
            "epsilon": ir.strategy.margin, "notes": outcome.notes, **_judgement(outcome),
            "wall_s": round(outcome.wall_s, 3), "timings": {k: round(v, 3) for k, v in outcome.timings.items()},
            "obligations": [entry_json(e, serialize_obligation) for e in entries],
            "model": ir.to_json(with_spans=True)}


def _judgement(outcome) -> dict:
    """Why the result is not certified, which subsystems' sets are negligible, and what held a
    step back with the settings checked to help (run/region.py, run/guidance.py): for people, not
    for `cvnlc recheck`."""
    out = {}
    if getattr(outcome, "reason", None):
        out["reason"] = outcome.reason
    if getattr(outcome, "negligible", None):
        out["negligible"] = {n: round(v, 8) for n, v in outcome.negligible.items()}
    if getattr(outcome, "guidance", None) is not None:
        out["guidance"] = outcome.guidance.to_json()
    return out


def write_certificate(out_dir: Path, cert: dict) -> Path:
    return atomic_write_text(Path(out_dir) / "certificate.json", json.dumps(cert, indent=1, sort_keys=False) + "\n")
