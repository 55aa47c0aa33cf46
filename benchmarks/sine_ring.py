"""Verification of a network whose couplings are not affine in their source: three pendulums joined
by sine springs (examples/pendulum/ring3_sine.net) with 16x16 neural candidates.

    python benchmarks/sine_ring.py [--weights DIR] [--baseline TREE] [--out DIR]

Trains the nets once (``cvnlc train``, skipped with --weights), then times ``cvnlc verify`` with
plots and estimates off in a fresh output directory (cold cache). --baseline TREE also runs the
same verification with the code of another checkout (e.g. ``git archive <commit> | tar -x -C
TREE``), one after the other on the same nets, and prints the ratio. Per run it prints the wall
time, the steps' timings, the certified area and the largest dimension of a reach query; the last
line is JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "examples" / "pendulum" / "ring3_sine.net"


def _cli(tree: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(tree), CVNL_PROGRESS_INTERVAL="off")
    # cwd=tree: `python -m` puts the working directory first on sys.path, ahead of PYTHONPATH, so a
    # run from the repository root would import its code, not the tree's
    return subprocess.run([sys.executable, "-m", "cvnl_lang.cli", *args], env=env, capture_output=True, text=True,
                          cwd=str(tree))


def verify(tree: Path, weights: Path, out: Path) -> dict:
    t0 = time.perf_counter()
    done = _cli(tree, "verify", str(MODEL), "--weights", str(weights), "-o", str(out), "--no-plots",
                "--no-estimates")
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"verify with {tree} exited {done.returncode}:\n{done.stdout[-2000:]}{done.stderr[-2000:]}")
    cert = json.loads((out / "certificate.json").read_text())
    reach = [o for o in cert["obligations"] if o["id"].startswith(("reach_band", "reach_direct"))]
    return {"tree": str(tree), "wall_s": round(wall, 1), "timings": cert.get("timings", {}),
            "area": round(sum(r.get("area", 0.0) for r in cert["region"].values()), 2),
            "reach_dimension": max((len(o["obligation"]["variables"]) for o in reach), default=0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, help="trained nets (skips training)")
    ap.add_argument("--baseline", type=Path, help="another checkout to run the same verification with")
    ap.add_argument("--out", type=Path, default=Path("out/bench_sine_ring"))
    args = ap.parse_args()
    args.out = args.out.resolve()   # the runs' working directory is the tree they run (see _cli)
    weights = args.weights.resolve() if args.weights else None
    if weights is None:
        t0 = time.perf_counter()
        done = _cli(ROOT, "train", str(MODEL), "-o", str(args.out / "trained"))
        if done.returncode != 0:
            raise SystemExit(f"training exited {done.returncode}:\n{done.stderr[-2000:]}")
        weights = args.out / "trained" / "weights"
        print(f"training: {time.perf_counter() - t0:.1f} s")
    runs = {}
    for name, tree in (("baseline", args.baseline and args.baseline.resolve()), ("this tree", ROOT)):
        if tree is None:
            continue
        r = verify(tree, weights, args.out / f"verify_{name.replace(' ', '_')}_{int(time.time())}")
        runs[name] = r
        print(f"{name} ({tree}): verify {r['wall_s']} s, area {r['area']}, reach queries of dimension "
              f"{r['reach_dimension']}, steps {r['timings']}")
    summary = {"model": MODEL.name, "wall_s": runs["this tree"]["wall_s"], "area": runs["this tree"]["area"],
               "reach_dimension": runs["this tree"]["reach_dimension"]}
    if "baseline" in runs:
        summary.update(baseline_wall_s=runs["baseline"]["wall_s"], baseline_area=runs["baseline"]["area"],
                       speedup=round(runs["baseline"]["wall_s"] / runs["this tree"]["wall_s"], 2))
        print(f"speed-up: {summary['speedup']}x (same nets, one run after the other)")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
