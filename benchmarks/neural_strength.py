"""Are neural candidates worth their cost beyond Van der Pol? Neural against quadratic certificates,
and the certified region against the report's compositional-limit estimate, on two networks:

* pendulum4: examples/pendulum/pendulum4.net (4 pendulums, torsion springs 0.1, 16x16 nets);
* power6 ring: six swing machines on a ring of sine lines of at most 0.1, written by
  `cvnlc generate power --subsystems 6 --line-max 0.1 --neural --q network` with 16x16 nets
  and `level_search = both`.

    python benchmarks/neural_strength.py [--only pendulum4|ring6] [--baseline TREE] [--out DIR]

Each model is run with `cvnlc run` (training included, `--jobs 2`, the model's own rounds) in a
fresh directory; per model it prints the wall time, the isolated quadratic and neural areas, the
best quadratic and neural reach areas, the final certified area and the limit estimate with the
ratio. --baseline TREE runs the same with the code of another checkout (`git archive <commit> |
tar -x -C TREE`), one after the other. The last line is JSON.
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


def _cli(tree: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(tree), CVNL_PROGRESS_INTERVAL="off")
    # cwd=tree: `python -m` puts the working directory first on sys.path, ahead of PYTHONPATH, so a
    # run from the repository root would import its code, not the tree's
    return subprocess.run([sys.executable, "-m", "cvnl_lang.cli", *args], env=env, capture_output=True, text=True,
                          cwd=str(tree))


def ring6_model(out: Path) -> Path:
    path = out / "power6_ring.net"
    done = _cli(ROOT, "generate", "power", "--subsystems", "6", "--line-max", "0.1", "--neural", "--q", "network",
                "-o", str(path))
    if done.returncode != 0:
        raise SystemExit(f"generate exited {done.returncode}:\n{done.stderr[-2000:]}")
    text = path.read_text()
    for old, new in (("hidden = [30, 30]", "hidden = [16, 16]"), ("level_search = uniform", "level_search = both")):
        if old not in text:
            raise SystemExit(f"the generated model has no `{old}`: update this benchmark")
        text = text.replace(old, new)
    path.write_text(text)
    return path


def _best(rows: list, prefix: str) -> float:
    return max((float(r.get("total_area") or 0.0) for r in rows
                if r["step"].startswith(prefix) and r.get("ok", True)), default=0.0)


def run(tree: Path, model: Path, out: Path) -> dict:
    t0 = time.perf_counter()
    done = _cli(tree, "run", str(model), "-o", str(out), "--jobs", "2", "--no-plots")
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"run with {tree} exited {done.returncode}:\n{done.stdout[-2000:]}{done.stderr[-2000:]}")
    report = json.loads((out / "report.json").read_text())
    rows = report["rows"]
    limit = ((report.get("truth_estimates") or {}).get("total") or {}).get("limit")
    final = float(report["final_total_area"])
    return {"tree": str(tree), "wall_s": round(wall, 1),
            "isolated_quadratic": round(_best(rows, "isolated(quadratic)"), 2),
            "isolated_neural": round(_best(rows, "isolated(neural)"), 2),
            "reach_quadratic": round(_best(rows, "reach(quadratic)"), 2),
            "reach_neural": round(_best(rows, "reach(neural)"), 2),
            "certified": round(final, 2), "limit": round(limit, 2) if limit else None,
            "certified_over_limit": round(final / limit, 4) if limit else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["pendulum4", "ring6"])
    ap.add_argument("--baseline", type=Path, help="another checkout to run the same models with")
    ap.add_argument("--out", type=Path, default=Path("out/bench_neural_strength"))
    args = ap.parse_args()
    args.out = args.out.resolve()   # the runs' working directory is the tree they run (see _cli)
    args.out.mkdir(parents=True, exist_ok=True)
    models = {"pendulum4": ROOT / "examples" / "pendulum" / "pendulum4.net", "ring6": ring6_model(args.out)}
    trees = {"new": ROOT} | ({"baseline": args.baseline.resolve()} if args.baseline else {})
    results: dict = {}
    for name, model in models.items():
        if args.only and name != args.only:
            continue
        for label, tree in trees.items():
            r = run(tree, model, args.out / f"{name}_{label}")
            results.setdefault(name, {})[label] = r
            print(f"{name} ({label}): {r['wall_s']} s; isolated quadratic {r['isolated_quadratic']}, neural "
                  f"{r['isolated_neural']}; reach quadratic {r['reach_quadratic']}, neural {r['reach_neural']}; "
                  f"certified {r['certified']} of a limit estimate {r['limit']} ({r['certified_over_limit']})")
    print(json.dumps({"benchmark": "neural_strength", "results": results}))


if __name__ == "__main__":
    main()
