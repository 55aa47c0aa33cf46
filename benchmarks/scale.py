"""Scale benchmark: generated Van der Pol networks of growing size, verified end to end.

For each size N: `cvnl_lang.generate.vdp_network(N, seed, density)` (quadratic candidates, uniform
level search, no training), then `verify_model(..., plots=False)` in a fresh child process, so
each size's peak memory (ru_maxrss of that process) is its own. Prints one line per size and ends
with one JSON line::

    {"sizes": [{"subsystems", "couplings", "obligations", "wall_s", "peak_mb", ...}, ...], ...}

    python benchmarks/scale.py [--sizes 10 30 100] [--seed 0] [--density 3] [--jobs N]
                               [--dask WORKERS] [--budget-s 900] [--profile DIR] [--out DIR]
    python benchmarks/scale.py --neural [--sizes 10 30 100] [--independent] [--compare-independent 10]

``--neural`` trains and verifies neural candidates in all three steps (benchmarks/scale_neural.py:
its record has train_s, verify_s, wall_s, area, area_quadratic, peak_rss_mb); ``--independent``
trains every instance from scratch; ``--compare-independent K`` retrains K sampled subsystems of the
largest size from scratch and compares their isolated certified areas with the amortised ones.

``obligations`` counts every verifier query the run decided (the ledger), ``certificate_obligations``
those the certificate rests on. ``wall_s`` is the verify_model call (load, derive, all steps,
certificate, report, SMT-LIB files); ``steps_s`` the strategy alone. With ``--dask W`` the
obligations go to a loopback LocalCluster of W single-threaded workers (their memory is not in
peak_mb). ``--profile DIR`` writes a cProfile per size, to find what grows faster than the network.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def run_one(args) -> dict:
    """Runs in the child: generate, verify, measure. Returns the size's record."""
    import torch
    torch.set_num_threads(1)
    from cvnl_lang.compiler.ir import SystemIR  # noqa: F401  (import cost outside the timing)
    from cvnl_lang.generate import vdp_network
    from cvnl_lang.verify.run.job import verify_model

    out = Path(args.out) / f"vdp{args.one}"
    out.mkdir(parents=True, exist_ok=True)
    model = out / f"vdp{args.one}.net"
    model.write_text(vdp_network(args.one, seed=args.seed, density=args.density))
    if args.tracemalloc:
        import tracemalloc
        tracemalloc.start()

    def verify(executor=None):
        kw = {"plots": False, "search": "uniform", "executor": executor, "console": None, "estimates": False}
        if args.jobs:
            kw["jobs"] = args.jobs
        if args.profile:
            import cProfile
            prof = cProfile.Profile()
            rc = prof.runcall(verify_model, model, out / "run", **kw).exit_code
            Path(args.profile).mkdir(parents=True, exist_ok=True)
            prof.dump_stats(str(Path(args.profile) / f"vdp{args.one}.prof"))
            return rc
        return verify_model(model, out / "run", **kw).exit_code

    t0 = time.perf_counter()
    if args.dask:
        from cvnl_lang.verify.executors import local_cluster
        with local_cluster(n_workers=args.dask) as executor:
            t0 = time.perf_counter()  # cluster start-up is not verification time
            rc = verify(executor)
            wall = time.perf_counter() - t0
    else:
        rc = verify()
        wall = time.perf_counter() - t0
    cert = json.loads((out / "run" / "certificate.json").read_text())
    report = json.loads((out / "run" / "report.json").read_text()) if (out / "run" / "report.json").exists() else {}
    couplings = len({(c["target"], c["source"]) for c in cert["model"]["couplings"]})
    rec = {"subsystems": args.one, "couplings": couplings,
           "obligations": _decided(report, cert), "certificate_obligations": len(cert["obligations"]),
           "wall_s": round(wall, 2), "peak_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
           "result": cert["result"], "exit": rc, "steps_s": round(sum(cert["timings"].values()), 2),
           "timings": cert["timings"], "mode": f"dask x{args.dask}" if args.dask else f"local jobs={args.jobs or 1}"}
    rec["wall_per_coupling_s"] = round(wall / couplings, 3) if couplings else None
    if args.tracemalloc:
        import tracemalloc
        rec["python_heap_peak_mb"] = round(tracemalloc.get_traced_memory()[1] / 2 ** 20, 1)
    return rec


def _decided(report: dict, cert: dict) -> int:
    for key in ("queries", "verifier_queries", "n_queries"):
        if isinstance(report.get(key), int):
            return report[key]
    return len(cert["obligations"])


BULKY = ("timings", "isolated_neural_by_subsystem", "mu", "warm_started_subsystems")


def _neural_summary(args, sizes: list[dict]) -> dict:
    """Cost per subsystem from the smallest to the largest size, the neural-over-quadratic area, and
    the comparison with independent training (a child process of its own)."""
    out: dict = {}
    done = [r for r in sizes if r.get("result") is not None]
    if len(done) >= 2:
        lo, hi = done[0], done[-1]
        out["wall_per_subsystem_ratio"] = {"from": lo["subsystems"], "to": hi["subsystems"],
                                           "ratio": round(hi["wall_per_subsystem_s"] / lo["wall_per_subsystem_s"], 3)}
    out["neural_over_quadratic"] = {r["subsystems"]: round(r["area"] / r["area_quadratic"], 3)
                                    for r in done if r.get("area_quadratic")}
    if args.compare_independent and done:
        record = Path(args.out) / "largest_record.json"
        record.parent.mkdir(parents=True, exist_ok=True)
        record.write_text(json.dumps(done[-1]))
        cmd = [sys.executable, __file__, "--compare-record", str(record), "--compare-independent",
               str(args.compare_independent), "--seed", str(args.seed), "--out", args.out]
        cmd += ["--jobs", str(args.jobs)] if args.jobs else []
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO,
                              env={**os.environ, "PYTHONPATH": str(REPO)})
        line = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
        out["independent_comparison"] = json.loads(line) if line.startswith("{") else {
            "error": (proc.stderr.strip().splitlines() or ["no output"])[-1]}
        print(f"independent comparison: {out['independent_comparison']}", file=sys.stderr, flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 30, 100])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--density", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=None, help="local worker processes (default: the model's)")
    ap.add_argument("--dask", type=int, default=0, help="verify through a LocalCluster of this many workers")
    ap.add_argument("--budget-s", type=float, help="give up on a size after this long (default 900 s, 2400 s "
                                                    "with --neural)")
    ap.add_argument("--profile", help="write cProfile stats per size into this directory")
    ap.add_argument("--tracemalloc", action="store_true", help="also measure the Python heap peak (slower)")
    ap.add_argument("--out", default="/tmp/cvnl_scale", help="work directory")
    ap.add_argument("--neural", action="store_true", help="neural candidates, trained, in all three steps")
    ap.add_argument("--independent", action="store_true", help="--neural: no warm starts between instances")
    ap.add_argument("--compare-independent", type=int, default=0, metavar="K",
                    help="--neural: retrain K sampled subsystems of the largest size from scratch")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)  # child mode
    ap.add_argument("--compare-record", help=argparse.SUPPRESS)  # child mode of --compare-independent
    args = ap.parse_args(argv)
    if args.budget_s is None:
        args.budget_s = 2400.0 if args.neural else 900.0
    if args.compare_record:
        from scale_neural import compare_independent
        large = json.loads(Path(args.compare_record).read_text())
        print(json.dumps(compare_independent(large, args.compare_independent, args.seed, args.out, args.jobs)))
        return 0
    if args.one:
        if args.neural:
            from scale_neural import run_one_neural
            print(json.dumps(run_one_neural(args)))
        else:
            print(json.dumps(run_one(args)))
        return 0
    sizes = []
    for n in args.sizes:
        cmd = [sys.executable, __file__, "--one", str(n), "--seed", str(args.seed), "--density", str(args.density),
               "--out", args.out, "--dask", str(args.dask)]
        cmd += ["--jobs", str(args.jobs)] if args.jobs else []
        cmd += ["--profile", args.profile] if args.profile else []
        cmd += ["--tracemalloc"] if args.tracemalloc else []
        cmd += ["--neural"] if args.neural else []
        cmd += ["--independent"] if args.independent else []
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.budget_s, cwd=REPO,
                                  env={**os.environ, "PYTHONPATH": str(REPO)})
            line = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
            rec = json.loads(line) if line.startswith("{") else {
                "subsystems": n, "error": (proc.stderr.strip().splitlines() or ["no output"])[-1]}
        except subprocess.TimeoutExpired:
            rec = {"subsystems": n, "timed_out": True, "wall_s": round(time.perf_counter() - t0, 1)}
        sizes.append(rec)
        print(f"N={n}: " + ", ".join(f"{k}={v}" for k, v in rec.items() if k not in BULKY), file=sys.stderr,
              flush=True)
    summary = {"sizes": [{k: v for k, v in r.items() if k not in BULKY} for r in sizes],
               "cores": os.cpu_count(), "load_avg_1m_end": round(os.getloadavg()[0], 2)}
    if args.neural:
        summary.update(_neural_summary(args, sizes))
    per = {r["subsystems"]: r.get("wall_per_coupling_s") for r in sizes if r.get("wall_per_coupling_s")}
    if len(per) >= 2:
        lo, hi = min(per), max(per)
        summary["per_coupling_ratio"] = {"from": lo, "to": hi, "ratio": round(per[hi] / per[lo], 3)}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
