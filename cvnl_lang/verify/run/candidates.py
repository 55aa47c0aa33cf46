"""Bind a derived model to its Lyapunov candidates: quadratic from P, neural from trained or
pre-trained weights, polynomial from the model text."""
from __future__ import annotations

from pathlib import Path

from cvnl_lang.compiler.passes.candidates import neural_candidate, polynomial_candidate, quadratic_candidate
from cvnl_lang.diagnostics import Diagnostic, ModelError


def find_weights_dir(ir, weights_dir: Path | None, out_dir: Path | None) -> Path | None:
    if weights_dir is not None:
        return Path(weights_dir)
    for ly in ir.lyapunov:
        if ly.kind == "weights" and ly.settings.get("format") == "dir":
            return Path(ly.settings["path"])
    if out_dir is not None and (Path(out_dir) / "weights").is_dir():
        return Path(out_dir) / "weights"
    return None


def build_candidates(ir, der, weights_dir: Path | None = None, out_dir: Path | None = None,
                     require_neural: bool = False) -> dict:
    names = [s.name for s in ir.subsystems]
    cands = {"quadratic": {n: quadratic_candidate(der, n) for n in names}}
    poly = {}
    for n in names:
        ly = ir.lyapunov_for(n, "polynomial")
        if ly is not None:
            terms = ly.settings.get("terms", {}).get(n)
            if terms:
                poly[n] = polynomial_candidate(der, n, terms)
    if len(poly) == len(names):
        cands["polynomial"] = poly
    elif any(ly.kind == "sos" for ly in ir.lyapunov):
        # SOS candidates come from semidefinite programming: a numerical claim, re-verified soundly
        # by the same steps as every other candidate.
        from cvnl_lang.sos.model import polynomial_candidates
        sos, results = polynomial_candidates(ir, der, progress=True,
                                             cache_dir=Path(out_dir) / "cache" if out_dir is not None else None)
        for n, cand in sos.items():
            cand.data["claimed_level"] = results[n].claimed_level
            cand.data["sdp_time_s"] = results[n].time_s
        cands["polynomial"] = sos
    wants_neural = any(ly.kind in ("neural", "weights") for ly in ir.lyapunov)
    if wants_neural:
        wdir = find_weights_dir(ir, weights_dir, out_dir)
        if wdir is None:
            if require_neural:
                raise ModelError([Diagnostic(
                    "E315", "the model declares a neural candidate but no trained weights were found",
                    ir.lyapunov[0].span if ir.lyapunov else None,
                    hint="run `cvnlc train FILE -o OUT` first, or pass `--weights DIR` with DIR/<subsystem>.pt|.npz")])
            return cands
        from cvnl_lang.train.weights import weights_for_subsystems
        layers = weights_for_subsystems(ir, wdir)
        neural = {}
        for n in names:
            ly = ir.lyapunov_for(n, "neural")
            act = ly.settings.get("activation", "tanh") if ly is not None else "tanh"
            neural[n] = neural_candidate(der, n, layers[n], act)
        cands["neural"] = neural
    return cands
