"""`cvnlc verify` as a function: load, derive, bind candidates, run the steps, write outputs."""
from __future__ import annotations

import json
import time
from fractions import Fraction
from pathlib import Path

from cvnl_lang.cli import EXIT_OK, EXIT_REFUTED, EXIT_UNKNOWN


def load_ir(path: Path):
    path = Path(path)
    if path.is_dir() and (path / "ir.json").exists():
        from cvnl_lang.compiler.ir import SystemIR
        return SystemIR.loads((path / "ir.json").read_text())
    from cvnl_lang.semantics import load_model
    return load_model(path)


def verify_model(model_path, out_dir, *, weights=None, search=None, solver=None, timeout=None, plots=True,
                 console=None, ir=None, jobs=None, executor=None, fallback_jobs=1, incremental=False) -> int:
    """jobs: worker processes (None: the model's `jobs` option, else fallback_jobs).
    incremental: start from the levels of OUT/certificate.json (an earlier run of this network) and
    keep them where they still certify: with the answer cache, an edit re-decides only its dependents."""
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.report.area import area_table
    from cvnl_lang.report.tables import build_report, write_report
    from cvnl_lang.verify.outputs.certificate import build_certificate, write_certificate
    from cvnl_lang.verify.run.engine import Context
    from cvnl_lang.verify.run.strategy import run_strategy
    from cvnl_lang.verify.run.candidates import build_candidates
    from cvnl_lang.verify.verifiers.builtin import verifier_for

    say = console.print if console is not None else print
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ir = ir if ir is not None else load_ir(model_path)
    der = derive(ir)
    cands = build_candidates(ir, der, weights, out_dir, require_neural=any(
        s == "reach(neural)" for s in ir.strategy.steps))
    search = search or ir.strategy.options.get("level_search", "both")
    verifier = verifier_for(ir.strategy, solver, timeout, jobs=jobs, executor=executor, fallback_jobs=fallback_jobs)
    say(f"verifying {ir.network}: {len(ir.subsystems)} subsystems, {len(ir.couplings)} couplings, "
        f"candidates {', '.join(cands)}, solver {verifier.name}, level search {search}")
    from cvnl_lang.verify.builtin import UnsupportedExpression
    from cvnl_lang.verify.run.strategy import previous_levels
    previous = {}
    if incremental:
        try:
            earlier = json.loads((out_dir / "certificate.json").read_text())
        except (OSError, ValueError):
            earlier = None
        if earlier is not None and earlier.get("network") == ir.network:
            previous = previous_levels(earlier)
        say(f"incremental: {'starting from the levels of the earlier certificate' if previous else 'no earlier certified run of this network in ' + str(out_dir)}")
    try:
        with _progress(console) as on_event:
            outcome = run_strategy(ir, der, cands, verifier, search=search, cache_dir=out_dir / "cache",
                                   on_event=on_event, previous=previous)
    except UnsupportedExpression as e:  # e.g. a function the built-in verifier has no enclosure for
        from cvnl_lang.diagnostics import Diagnostic, ModelError
        raise ModelError([Diagnostic("E420", f"the built-in verifier cannot evaluate this model: {e}",
                                     ir.subsystems[0].span if ir.subsystems else None,
                                     hint="use the functions listed in LANGUAGE.md, or `--solver dreal`")]) from None
    finally:
        close = getattr(verifier, "close", None)
        if close is not None:
            close()  # the worker pool lives for the steps only
    eps = Fraction(ir.strategy.margin)
    ctx = Context(ir, der, cands, outcome.ledger, eps=eps, margin=eps)
    areas = {}
    for n, r in outcome.region.items():
        areas.update(area_table(ctx, r["candidate"], {n: r["level"]}))
    cert = build_certificate(ir, cands, outcome, areas=areas)
    if getattr(outcome, "linearisation", None) is not None:
        cert["linearisation"] = outcome.linearisation  # the eigenvalue a refutation rests on, or the hint
    write_certificate(out_dir, cert)
    rep = build_report(ctx, outcome)
    write_report(out_dir, rep)
    if plots:
        from cvnl_lang.report.plots import plot_all
        plot_all(ctx, outcome, out_dir)
    _emit_smt(ir, der, cands, outcome, out_dir, say)
    say(f"result: {outcome.result}; total certified area {rep['final_total_area']:.2f}; "
        f"{time.perf_counter() - t0:.1f} s; wrote {out_dir}/certificate.json, report.md, plots/, smt/")
    for note in outcome.notes:
        say(f"  note: {note}")
    return {"certified": EXIT_OK, "refuted": EXIT_REFUTED}.get(outcome.result, EXIT_UNKNOWN)


class _progress:
    """A live status line: obligations decided so far by answer, and the one running now."""

    def __init__(self, console):
        self.console = console
        self.counts: dict[str, int] = {}
        self.t0 = time.perf_counter()

    def __enter__(self):
        try:
            from rich.console import Console
            self.console = self.console or Console(stderr=True)
            self.status = self.console.status("starting")
            self.status.start()
        except Exception:  # no terminal features: stay quiet
            self.status = None
        return self.event

    def event(self, what: str, ob) -> None:
        if what != "running":
            self.counts[what] = self.counts.get(what, 0) + 1
        if self.status is not None:
            done = ", ".join(f"{k.lower()} {v}" for k, v in sorted(self.counts.items()))
            self.status.update(f"[{time.perf_counter() - self.t0:6.1f}s] {done or 'queued'} | running {ob.id}")

    def __exit__(self, *exc):
        if self.status is not None:
            self.status.stop()
        return False


def _write_run_files(ir, cands, outcome, out_dir: Path) -> None:
    """ir.json, bounds.json and weights/<S>.npz: what `cvnlc emit-smt RUN_DIR` re-reads."""
    import numpy as np

    from cvnl_lang.fsutil import atomic_write_bytes, atomic_write_text
    from cvnl_lang.verify.outputs.bind import record_json

    atomic_write_text(out_dir / "ir.json", ir.dumps())
    atomic_write_text(out_dir / "bounds.json", json.dumps(record_json(outcome, ir.strategy.margin), indent=1) + "\n")
    for n, cand in cands.get("neural", {}).items():
        import io
        nf = next(iter(cand.functions.values()))
        buf = io.BytesIO()
        np.savez(buf, **{f"{k}{i}": a for i, (W, b) in enumerate(nf.layers) for k, a in (("W", W), ("b", b))})
        atomic_write_bytes(out_dir / "weights" / f"{n}.npz", buf.getvalue())


def _emit_smt(ir, der, cands, outcome, out_dir, say) -> None:
    """SMT-LIB files of the obligations the certificate rests on (paper forms at the final levels)."""
    from cvnl_lang.compiler.backends.smtlib.levels import emit_for_run
    from cvnl_lang.verify.outputs.bind import record_json

    _write_run_files(ir, cands, outcome, Path(out_dir))
    if outcome.result != "certified":
        return
    record = json.loads(json.dumps(record_json(outcome, ir.strategy.margin)))
    # the record's learned-candidate stages ("neural_incl", "neural_k") hold whichever learned kind ran
    learned = cands.get("neural") or cands.get("polynomial")
    from cvnl_lang.compiler.backends.smtlib.printer import UnsupportedTerm
    try:
        paths = emit_for_run(ir, der, record, Path(out_dir) / "smt", neural=learned)
    except (UnsupportedTerm, RecursionError) as e:
        # the certificate stands on the built-in verifier's answers; only the files for external solvers are missing
        say(f"  note: no SMT-LIB files: an obligation cannot be written in SMT-LIB ({type(e).__name__}: {e})")
        return
    say(f"  wrote {len(paths)} SMT-LIB files under {out_dir}/smt")
