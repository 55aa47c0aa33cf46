"""cvnlc verify FILE -o OUT: the paper's steps, a certificate, a report, plots and SMT-LIB files."""
from __future__ import annotations

from pathlib import Path


def add_arguments(p):
    p.add_argument("model", help=".net file (or a directory from `cvnlc compile` holding ir.json)")
    p.add_argument("-o", "--out", required=True, help="output directory")
    p.add_argument("--weights", help="directory with <subsystem>.pt or .npz pre-trained weights")
    p.add_argument("--search", choices=["uniform", "per_subsystem", "both"],
                   help="level search (default: the model's, else both)")
    p.add_argument("--solver", choices=["builtin", "dreal"], help="override the model's solver")
    p.add_argument("--timeout", type=float, help="per-obligation time limit in seconds")
    p.add_argument("--no-plots", action="store_true", help="skip plots")
    p.add_argument("--no-estimates", action="store_true",
                   help="skip the report's simulation estimates of the true and best possible regions")
    p.add_argument("--jobs", type=int, help="worker processes for independent obligations "
                                             "(default: the model's `jobs`, else one per CPU core)")
    p.add_argument("--scheduler", help="send obligations to a Dask cluster at this address (tcp://HOST:PORT)")
    p.add_argument("--incremental", action="store_true",
                   help="start from the levels of OUT/certificate.json and keep them where they still "
                        "certify (with OUT/cache, an edit re-decides only what depends on it)")
    p.add_argument("--recheck", action="store_true",
                   help="then re-derive the certificate's claim with the independent checker (`cvnlc recheck`), "
                        "using --jobs processes")


def run(args) -> int:
    from cvnl_lang.verify.run.job import verify_model
    executor = None
    if args.scheduler:
        from cvnl_lang.verify.executors import DaskExecutor
        executor = DaskExecutor(args.scheduler)
    from cvnl_lang import progress
    with progress.session():
        rc = verify_model(Path(args.model), Path(args.out), weights=Path(args.weights) if args.weights else None,
                          search=args.search, solver=args.solver, timeout=args.timeout, plots=not args.no_plots,
                          estimates=not args.no_estimates, jobs=args.jobs, fallback_jobs=machine_jobs(),
                          executor=executor, incremental=args.incremental).exit_code
    if rc == 0 and getattr(args, "recheck", False):
        rc = recheck_run(Path(args.out), args.jobs or machine_jobs())
    return rc


def recheck_run(out: Path, jobs: int) -> int:
    """The independent re-check of a finished run: 0 when its claim is re-derived, else 1."""
    import time
    from cvnl_lang.verify.check import check_run
    t0 = time.perf_counter()
    report = check_run(str(out), jobs=max(1, jobs))
    wall = time.perf_counter() - t0
    checked = len(report.rechecked)
    if report.ok:
        print(f"recheck: the claim is re-derived ({report.answers_used} answers re-checked with arb, {wall:.1f} s)")
        return 0
    print(f"recheck: REJECTED at {report.failure} ({checked} answers re-checked, {wall:.1f} s)")
    return 1



def resume_hint(args) -> str:
    """Printed after "interrupted:" (the ledger stores each answer in OUT/cache as it is decided)."""
    return f"the answers decided so far are kept in {Path(args.out) / 'cache'}; run the same command again to resume"


def machine_jobs() -> int:
    """The command line's default number of verification workers: one per core (at most 8)."""
    import os
    return max(1, min(os.cpu_count() or 1, 8))
