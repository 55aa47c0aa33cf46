"""Grid benchmark: generated power networks of growing size, verified end to end with the CLI.

For each size N: ``cvnlc generate power --subsystems N --seed SEED`` (its default lines, up to 0.2,
and dampings) into a work directory, then ``cvnlc verify MODEL -o DIR --jobs J --no-plots
--no-estimates`` in a fresh output directory (cold cache), in its own process group, given up after
``--budget-s``. Per size it records the result (certified / unknown / refuted, from the run's
certificate.json, else report.json, else the exit code), the exit code, the verify wall time, the
time per machine, the certified area, the certified form when the certificate names one (its key
"form"), the network form's level where there is one, and the reason when it did not certify.
Prints a table and ends with one JSON line::

    {"benchmark": "grids", "sizes": [...], "results": {"10": {...}, ...},
     "time_per_machine_ratio_100_over_10": ..., ...}

    python benchmarks/grids.py [--sizes 10 30 100] [--seed 0] [--jobs 2] [--budget-s 900] [--out DIR]

The ratio compares the time per machine of the two sizes when both are certified (the time to an
"unknown" is not the cost of a certificate); it is null otherwise. A size that fails, times out or
cannot be read is reported as such and the other sizes still run. Without ``--out`` the work goes to
a temporary directory that is removed at the end.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXIT_RESULTS = {0: "certified", 1: "refuted", 2: "unknown"}  # cvnlc's documented exit codes


def _cli_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "cvnl_lang.cli", *args]


def _cli_env() -> dict:
    # this checkout's code, no heartbeat lines, one torch thread (the machine's cores go to --jobs)
    return dict(os.environ, PYTHONPATH=str(ROOT), CVNL_PROGRESS_INTERVAL="off", OMP_NUM_THREADS="1")


def _run_in_own_group(cmd: list[str], budget_s: float) -> tuple[int | None, str, str, float]:
    """Runs cmd in a new process group; on timeout ends that group (the CLI and its workers), so
    no worker outlives the size. Returns (exit code or None on timeout, stdout, stderr, wall)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=_cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=budget_s)
        return proc.returncode, out, err, time.perf_counter() - t0
    except subprocess.TimeoutExpired:
        for sig, grace in ((signal.SIGTERM, 10), (signal.SIGKILL, 10)):
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                out, err = proc.communicate(timeout=grace)
                break
            except subprocess.TimeoutExpired:
                out, err = "", ""
        return None, out or "", err or "", time.perf_counter() - t0


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def _last_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[-1].strip() if lines else ""


def _total_area(cert: dict) -> float | None:
    region = cert.get("region")
    if not isinstance(region, dict):
        return None
    areas = [r.get("area") for r in region.values() if isinstance(r, dict) and isinstance(r.get("area"), (int, float))]
    return round(sum(areas), 3) if areas else None


def run_size(n: int, args, work: Path) -> dict:
    """Generates and verifies the N-machine grid; returns its record (never raises for a bad run)."""
    rec: dict = {"machines": n}
    model = work / f"power{n}_s{args.seed}.net"
    out = work / f"power{n}_s{args.seed}"
    gen = subprocess.run(_cli_command("generate", "power", "--subsystems", str(n), "--seed", str(args.seed),
                                      "-o", str(model)),
                         cwd=ROOT, env=_cli_env(), capture_output=True, text=True)
    if gen.returncode != 0 or not model.exists():
        rec.update(result="error", exit=gen.returncode,
                   reason=f"generate failed: {_last_line(gen.stderr) or _last_line(gen.stdout) or 'no output'}")
        return rec
    shutil.rmtree(out, ignore_errors=True)  # a cold run: no answers cached from an earlier one
    cmd = _cli_command("verify", str(model), "-o", str(out), "--jobs", str(args.jobs), "--no-plots", "--no-estimates")
    rc, stdout, stderr, wall = _run_in_own_group(cmd, args.budget_s)
    rec.update(exit=rc, wall_s=round(wall, 2))
    if rc is None:
        rec.update(result="timed out", reason=f"gave up after {args.budget_s:g} s")
        return rec
    rec["time_per_machine_s"] = round(wall / n, 3)
    cert = _read_json(out / "certificate.json")
    report = _read_json(out / "report.json")
    result = cert.get("result") or report.get("result") or EXIT_RESULTS.get(rc, "error")
    rec["result"] = result
    rec["couplings"] = len(cert.get("model", {}).get("couplings", [])) or None
    rec["form"] = cert.get("form")
    # the certified area: the certificate's per-subsystem regions, else the report's total (the
    # network form's region is one sublevel set of V, whose slices the report measures)
    rec["area"] = _total_area(cert)
    if rec["area"] is None and result == "certified" and isinstance(report.get("final_total_area"), (int, float)):
        rec["area"] = round(report["final_total_area"], 3)
    network_cert = cert.get("network_certificate")
    if isinstance(network_cert, dict) and isinstance(network_cert.get("level_float"), (int, float)):
        rec["level"] = network_cert["level_float"]
    rec["steps_s"] = round(sum(cert["timings"].values()), 2) if isinstance(cert.get("timings"), dict) else None
    if result != "certified":
        rec["reason"] = (cert.get("reason") or report.get("reason") or _last_line(stderr)
                         or _last_line(stdout) or f"exit {rc}")
    return rec


def _ratio(results: dict, lo: int, hi: int) -> float | None:
    a, b = results.get(str(lo), {}), results.get(str(hi), {})
    if a.get("result") == "certified" and b.get("result") == "certified" and a.get("time_per_machine_s"):
        return round(b["time_per_machine_s"] / a["time_per_machine_s"], 3)
    return None


def _table(records: list[dict]) -> str:
    head = f"{'machines':>8}  {'result':<10} {'exit':>4}  {'wall s':>8}  {'s/machine':>9}  {'area':>8}  form / reason"
    rows = [head, "-" * len(head)]
    for r in records:
        def show(key, fmt):
            return fmt.format(r[key]) if isinstance(r.get(key), (int, float)) else "-"
        tail = r.get("form") or ""
        if r.get("reason"):
            tail = f"{tail}  {r['reason']}".strip()
        rows.append(f"{r['machines']:>8}  {r['result']:<10} {show('exit', '{}'):>4}  {show('wall_s', '{:.1f}'):>8}  "
                    f"{show('time_per_machine_s', '{:.3f}'):>9}  {show('area', '{:.2f}'):>8}  {tail}")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 30, 100])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2, help="cvnlc verify --jobs (default 2)")
    ap.add_argument("--budget-s", type=float, default=900.0, help="give up on a size after this long (default 900)")
    ap.add_argument("--out", type=Path, help="work directory, kept (default: a temporary one, removed)")
    args = ap.parse_args(argv)
    if any(n < 1 for n in args.sizes) or args.jobs < 1 or args.budget_s <= 0:
        ap.error("--sizes and --jobs must be positive integers, --budget-s a positive number of seconds")
    work = args.out or Path(tempfile.mkdtemp(prefix="cvnl_grids_"))
    work.mkdir(parents=True, exist_ok=True)
    records = []
    try:
        for n in args.sizes:
            rec = run_size(n, args, work)
            records.append(rec)
            print(f"N={n}: " + ", ".join(f"{k}={v}" for k, v in rec.items() if k != "machines"),
                  file=sys.stderr, flush=True)
    finally:
        if args.out is None:
            shutil.rmtree(work, ignore_errors=True)
    print(_table(records))
    results = {str(r["machines"]): {k: v for k, v in r.items() if k != "machines"} for r in records}
    summary = {"benchmark": "grids", "sizes": args.sizes, "results": results,
               "time_per_machine_ratio_100_over_10": _ratio(results, 10, 100),
               "seed": args.seed, "jobs": args.jobs, "cores": os.cpu_count(),
               "load_avg_1m_end": round(os.getloadavg()[0], 2)}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
