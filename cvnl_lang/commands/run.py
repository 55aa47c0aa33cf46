"""cvnlc run FILE -o OUT: compile, train (unless weights are given or already trained), verify."""
from __future__ import annotations

from pathlib import Path

from cvnl_lang.commands.argtypes import int_in
from cvnl_lang.semantics.lyapunov import MAX_COUPLING_ROUNDS


def add_arguments(p):
    p.add_argument("model", help=".net file")
    p.add_argument("-o", "--out", required=True, help="output directory")
    p.add_argument("--weights", help="pre-trained weights directory (skips training, and the model's coupling rounds "
                                         "unless --coupling-rounds is given)")
    p.add_argument("--jobs", type=int, help="parallel training processes and verification workers "
                                             "(default: one per CPU core)")
    p.add_argument("--epochs", type=int, help="override training epochs (smoke runs)")
    p.add_argument("--collocation", type=int, help="override collocation points")
    p.add_argument("--data", type=int, help="override data points")
    p.add_argument("--no-amortise", action="store_true",
                   help="train every instance of a template from scratch (default: instances after the "
                        "first fine-tune from a trained neighbour)")
    p.add_argument("--coupling-rounds", type=int_in(0, MAX_COUPLING_ROUNDS), metavar="N",
                   help="then up to N rounds of coupling-aware fine-tuning, each verified (train/coupled.py); "
                        "the certificate is the best round's (default: the model's `coupling_rounds`, none with "
                        "--weights; 0: none)")
    p.add_argument("--round-target", choices=["certified", "limit"], default="certified",
                   help="the neighbours' sets the first round trains against: their certified sets, or the "
                        "report's estimated compositional limit where it has one")
    p.add_argument("--search", choices=["uniform", "per_subsystem", "both"])
    p.add_argument("--timeout", type=float, help="per-obligation time limit in seconds")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--no-estimates", action="store_true",
                   help="skip the report's simulation estimates of the true and best possible regions")
    p.add_argument("--scheduler", help="train and verify on a Dask cluster at this address (tcp://HOST:PORT)")
    p.add_argument("--recheck", action="store_true",
                   help="then re-derive the certificate's claim with the independent checker (`cvnlc recheck`)")


def run(args) -> int:
    from cvnl_lang import progress
    with progress.session():
        return _run(args)


def _run(args) -> int:
    from cvnl_lang import progress
    from cvnl_lang.commands.verify import machine_jobs, recheck_run
    from cvnl_lang.compiler.load import load_ir
    from cvnl_lang.verify.run.job import verify_model
    out = Path(args.out)
    ir = load_ir(Path(args.model))
    from cvnl_lang.commands.compile import write_outputs
    write_outputs(ir, out, args)
    weights = Path(args.weights) if args.weights else None
    executor = None
    if args.scheduler:
        from cvnl_lang.verify.executors import DaskExecutor
        executor = DaskExecutor(args.scheduler)
    wants_neural = any(ly.kind == "neural" for ly in ir.lyapunov) and "reach(neural)" in ir.strategy.steps
    rounds = _rounds(args, ir) if wants_neural else 0
    if rounds:
        progress.current().section(f"round 0 of {rounds}: " + ("nets trained for each subsystem alone"
                                   if weights is None else f"the nets in {weights}") + ", then verification")
    if wants_neural and weights is None:
        from cvnl_lang.train.runner import train_all
        overrides = {k: getattr(args, k) for k in ("epochs", "collocation", "data") if getattr(args, k) is not None}
        train_all(ir, out, jobs=args.jobs or machine_jobs(), overrides=overrides or None, progress=True,
                  executor=executor, amortised=not args.no_amortise)

    def verify(weights_dir, final=True, estimates=None):
        """The ``VerifyRun`` of the model with the nets in ``weights_dir``, its outputs written to OUT."""
        estimates = final if estimates is None else estimates
        # a round's verification is not the end of the job: its result line is the round's line
        console = None if final else _RoundConsole()
        progress.current().enter("verification: deriving the model, loading the candidates")
        return verify_model(Path(args.model), out, weights=weights_dir, search=args.search, timeout=args.timeout,
                            plots=final and not args.no_plots, estimates=estimates and not args.no_estimates, ir=ir,
                            jobs=args.jobs, fallback_jobs=machine_jobs(), executor=executor,
                            console=console)

    # before coupling-aware rounds: no plots, and the estimates only where the first round aims at
    # their compositional limit (the final outputs compute them once, for the final certificate)
    first = verify(weights, final=not rounds, estimates=not rounds or args.round_target == "limit")
    rc = first.exit_code
    if rounds:
        rc = _coupling_rounds(args, ir, out, weights or out / "weights", verify, executor, rounds, first)
    if rc == 0 and args.recheck:
        rc = recheck_run(out, args.jobs or machine_jobs())
    return rc


class _RoundConsole:
    """``verify_model``'s console for the verification of a round: its lines go out as they do
    without a console, except the closing "result: ..." line, which would read like the end of the
    job (``run_rounds`` says "round k: ..." instead; the final outputs print it once)."""

    RESULT_PREFIX = "result: "

    def print(self, text="", *args, **kwargs):
        if str(text).startswith(self.RESULT_PREFIX):
            return
        print(text, *args, **kwargs)

    def status(self, *args, **kwargs):
        from rich.console import Console
        return Console(stderr=True).status(*args, **kwargs)


def _rounds(args, ir) -> int:
    """Rounds asked by --coupling-rounds, else by the model; nets given with --weights are certified as
    they are unless rounds are asked for on the command line."""
    if args.coupling_rounds is not None:
        return args.coupling_rounds
    from cvnl_lang.train.coupled import declared_rounds
    declared = declared_rounds(ir)
    if declared and args.weights:
        import sys
        print(f"note: the model's coupling_rounds = {declared} are skipped: --weights nets are verified as "
              f"given (--coupling-rounds {declared} fine-tunes them)", file=sys.stderr)
        return 0
    return declared


def _coupling_rounds(args, ir, out: Path, weights: Path, verify, executor, rounds: int, first) -> int:
    import sys
    from cvnl_lang.commands.verify import machine_jobs
    from cvnl_lang.train.coupled import run_rounds
    from cvnl_lang import progress
    history, best = run_rounds(ir, out, rounds=rounds, weights=weights,
                               jobs=args.jobs or machine_jobs(), executor=executor,
                               verify=lambda wdir: verify(wdir, final=False),
                               options={"target": args.round_target}, first_run=first)
    areas = ", ".join(f"round {r.round} {r.result} {r.area:.2f}" for r in history)
    print(f"rounds: {areas}; final certificate: round {best.round} (nets in {best.weights})", file=sys.stderr)
    if best.run is None:   # no verification kept for it (never so from run_rounds): verify its nets again
        progress.current().section(f"final: verifying round {best.round}'s nets for the certificate, report and plots")
        return verify(best.weights, final=True).exit_code
    progress.current().section(f"final: round {best.round}'s certificate, report and plots, from its own verification")
    return _write_final(args, out, best.run, run_files=best is not history[-1])


def _write_final(args, out: Path, run, run_files: bool = True) -> int:
    """OUT's outputs from the best round's own verification ``run``: what its verification wrote
    (certificate.json with its answers in OUT/cache, and with ``run_files`` the run files and smt/,
    which later rounds overwrote), now with the report's estimates and the plots; then the result
    line, once. Nothing is verified again."""
    import time

    from cvnl_lang import progress
    from cvnl_lang.verify.outputs.write import write_run
    from cvnl_lang.verify.run.job import result_line
    t0 = time.perf_counter()
    estimates, plots = not args.no_estimates, not args.no_plots
    progress.current().phase("writing the certificate, report" + (", estimates" if estimates else "")
                             + (" and plots" if plots else ""))
    report = write_run(run, out, plots=plots, estimates=estimates, run_files=run_files)
    print(f"{result_line(run.outcome, report['final_total_area'])}; the final outputs {time.perf_counter() - t0:.1f} s; "
          f"wrote {out}/certificate.json, report.md, plots/, smt/")
    for note in run.outcome.notes:
        print(f"  note: {note}")
    return run.exit_code


def resume_hint(args) -> str:
    """Printed after "interrupted:": finished weights and epoch checkpoints stay in OUT/weights, and
    the answers decided so far in OUT/cache."""
    out = Path(args.out)
    return (f"trained weights and checkpoints are kept in {out / 'weights'}, the answers decided so far in "
            f"{out / 'cache'}; run the same command again to resume")
