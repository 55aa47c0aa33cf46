"""Training benchmark: per-subsystem wall time, final Zubov residual and data losses, per preset.

    python benchmarks/train_bench.py [--subsystems S1,S2] [--preset fast|paper|both] [--jobs 1]
                                     [--workers 2] [--epochs N] [--out DIR] [--hidden 30,30]

Trains the vdp10 (density 3) subsystems from freshly emitted scripts (a fresh output directory,
so nothing is skipped; the trajectory data cache is shared between presets) and ends with one
JSON line. "cpu" is the script's own process time, the figure to compare on a busy machine.
Losses are on held-out points: 20,000 fresh collocation points for the residual, 1,000
fresh trajectories for the data MSE. Run it on an otherwise idle machine for timings: each
script uses one torch thread per process, --jobs scripts at a time, each running its restarts in
--workers processes (default 2: on 2 cores one subsystem's two restarts run side by side, so
"wall" is the time one subsystem takes on the machine; "cpu" sums its processes).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from cvnl_lang.compiler.backends.training.emit import emit_training_scripts  # noqa: E402
from ir_fixtures import NEURAL_2x30, vdp10  # noqa: E402


def run_job(job, out: Path, cache: Path, workers: int) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    t0 = time.time()
    proc = subprocess.run([sys.executable, str(job.script), "--out", str(out), "--cache", str(cache),
                           "--progress", "jsonl", "--workers", str(workers)], capture_output=True, text=True, env=env)
    wall = time.time() - t0
    if proc.returncode != 0:
        return {"job": job.name, "subsystems": job.subsystems, "error": proc.stderr.strip().splitlines()[-1:]}
    meta = json.loads((out / f"{job.subsystems[0]}.json").read_text())
    f = meta["final_losses"]
    return {"job": job.name, "subsystems": job.subsystems, "wall_s": round(wall, 1),
            "train_s": round(meta["seconds"], 1), "cpu_s": round(meta.get("cpu_seconds", float("nan")), 1),
            "residual_holdout": f["residual_holdout"],
            "data_mse_holdout": f["data_mse_holdout"], "boundary_holdout": f["boundary_holdout"],
            "w_at_origin": f["w_at_origin"], "weights": str(out / f"{job.subsystems[0]}.pt"),
            "workers": meta.get("workers"), "restart_estimates": [round(e["area"], 3) for e in meta["restarts"]["estimates"]]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subsystems", default="S1,S2,S7", help="comma-separated subsystem names (default S1,S2,S7)")
    ap.add_argument("--preset", choices=["fast", "paper", "both"], default="fast")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2, help="processes per script for its restarts")
    ap.add_argument("--epochs", type=int, help="override epochs (quick looks only)")
    ap.add_argument("--hidden", default="30,30")
    ap.add_argument("--out", help="keep the weights here (default: a temporary directory)")
    args = ap.parse_args()
    wanted = [s.strip() for s in args.subsystems.split(",") if s.strip()]
    presets = ["fast", "paper"] if args.preset == "both" else [args.preset]
    settings = dict(NEURAL_2x30, hidden=[int(h) for h in args.hidden.split(",")])
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="cvnl-train-bench-"))
    cache = base / "cache"
    results = []
    for preset in presets:
        jobs = emit_training_scripts(vdp10(3, neural=settings), base / preset, preset=preset,
                                     overrides={"epochs": args.epochs} if args.epochs else None)
        chosen = [j for j in jobs if any(s in wanted for s in j.subsystems)]
        out = base / preset / "weights"
        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            rows = list(pool.map(lambda j: run_job(j, out, cache, args.workers), chosen))
        for row in rows:
            row["preset"] = preset
            results.append(row)
            if "error" in row:
                print(f"{preset:6} {row['job']:4} FAILED {row['error']}")
            else:
                print(f"{preset:6} {','.join(row['subsystems']):8} wall {row['wall_s']:7.1f} s  cpu {row['cpu_s']:7.1f} s  "
                      f"residual {row['residual_holdout']:.2e}  data MSE {row['data_mse_holdout']:.2e}  "
                      f"boundary {row['boundary_holdout']:.1e}  W(0) {row['w_at_origin']:+.1e}", flush=True)
    print(json.dumps({"benchmark": "train", "cpu_count": os.cpu_count(), "hidden": settings["hidden"],
                      "results": results}))
    return 0 if all("error" not in r for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
