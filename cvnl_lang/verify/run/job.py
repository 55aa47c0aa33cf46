"""`cvnlc verify` as a function: load, derive, bind candidates, run the steps; the outputs are
written by ``verify.outputs.write``."""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from cvnl_lang.compiler.load import load_ir
from cvnl_lang.exit_codes import for_result


@dataclass
class VerifyRun:
    """A finished verification: the model, its derivation and candidates, and the strategy's outcome
    (with the context its steps ran in, which the report reads)."""
    ir: object
    derivation: object
    candidates: dict
    outcome: object
    total_area: float = 0.0
    wall_s: float = 0.0

    @property
    def context(self):
        return self.outcome.context

    @property
    def result(self) -> str:
        return self.outcome.result

    @property
    def exit_code(self) -> int:
        return for_result(self.outcome.result)


def verify_model(model_path, out_dir, *, weights=None, search=None, solver=None, timeout=None, plots=True,
                 console=None, ir=None, jobs=None, executor=None, fallback_jobs=1, incremental=False,
                 estimates=True) -> VerifyRun:
    """jobs: worker processes (None: the model's `jobs` option, else fallback_jobs).
    incremental: start from the levels of OUT/certificate.json (an earlier run of this network) and
    keep them where they still certify: with the answer cache, an edit re-decides only its dependents.
    estimates: the report's simulation estimates of how far the certificate is from the truth
    (report/truth.py; seconds per run, never part of the certificate)."""
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.verify.outputs.write import write_run
    from cvnl_lang.verify.run.strategy import run_strategy
    from cvnl_lang.verify.run.candidates import build_candidates
    from cvnl_lang.verify.verifiers.builtin import verifier_for

    say = console.print if console is not None else print
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ir = ir if ir is not None else load_ir(model_path)
    if ir.strategy.options.get("system") == "fault_on":
        from cvnl_lang.diagnostics import Diagnostic, ModelError
        raise ModelError([Diagnostic("E309", f"{ir.network} is a fault-on model: it is not verified on its own",
                                     ir.strategy.span, hint="list it in the post-fault model's "
                                     "`verify { faults = [...] }`")])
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
        verifier.close()  # the worker pool lives for the steps only
    run = VerifyRun(ir, der, cands, outcome)
    t_write = time.perf_counter()
    from cvnl_lang import progress
    progress.current().phase("writing the certificate, report" + (", estimates" if estimates else "")
                             + (" and plots" if plots else ""))
    rep = write_run(run, out_dir, plots=plots, estimates=estimates, say=say)
    run.total_area, run.wall_s = rep["final_total_area"], time.perf_counter() - t0
    writing = time.perf_counter() - t_write
    say(f"{result_line(outcome, run.total_area)}; {run.wall_s:.1f} s in all (loading and deriving "
        f"{max(0.0, run.wall_s - outcome.wall_s - writing):.1f} s, the verification steps {outcome.wall_s:.1f} s, "
        f"the report, plots and files {writing:.1f} s); wrote {out_dir}/certificate.json, report.md, plots/, smt/")
    for note in outcome.notes:
        say(f"  note: {note}")
    return run


def result_line(outcome, total: float) -> str:
    """'result: certified; total area 12.40', with what qualifies it: the reason of an unknown
    result, the subsystems of a negligible region (run/region.py)."""
    from cvnl_lang.verify.run.region import NEGLIGIBLE_SHARE, negligible_text
    head = f"result: {outcome.result}"
    if outcome.result != "certified" and outcome.reason:
        head += f" ({outcome.reason})"
    elif outcome.result == "certified" and outcome.negligible:
        head += (f", but negligible: {negligible_text(outcome.negligible)} of the domain's measure "
                 f"(below {NEGLIGIBLE_SHARE:.0%})")
    network = getattr(outcome, "network", None)
    if outcome.result == "certified" and network is not None and network.ok:
        # one set of the whole network's space: the number is its slices' total (report.md says so)
        head = head.replace("certified", "certified (network form)", 1)
        return f"{head}; level c = {float(network.level):.6g}, slice area total {total:.2f}"
    # the words other tools and the README quote ("result: certified; total certified area 12.40");
    # for subsystems of other dimensions the number is the sum of their measures (report.md says so)
    return f"{head}; total certified area {total:.2f}"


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
