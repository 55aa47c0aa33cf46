"""The neural side of the scale benchmark (`benchmarks/scale.py --neural`).

Per size N, in a fresh child process: a generated Van der Pol network with a neural candidate
(`vdp_network(N, seed, density, neural=True)`: all three steps, reach(neural) included), trained with
`train_all` (amortised across the template's instances unless --independent) and verified with
`verify_model` (plots and estimates off), both with the same number of local processes. The record::

    subsystems, couplings, trained (distinct training jobs), warm_started, train_s, train_cpu_s,
    verify_s, wall_s (train + verify), wall_per_subsystem_s, result, area (final certified area),
    area_quadratic (the quadratic candidates' certified area in the same run), area_isolated_neural,
    peak_rss_mb (largest resident set of this process or any process it started: training scripts,
    their restarts, verification workers)

``--compare-independent K`` then picks K warm-started subsystems of the largest size with distinct mu (seeded)
and trains them again from scratch in an uncoupled K-subsystem network, so their isolated certified
areas (the verifier's isolated(neural) step, the same procedure in both runs) can be set against
the amortised nets' from the large run.
"""
from __future__ import annotations

import json
import random
import resource
import time
from pathlib import Path

NEURAL_BLOCK_STEPS = "[local, reach(quadratic), reach(neural)]"


def _peak_rss_mb() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return round(max(own, children) / 1024, 1)


def _train_and_verify(model: Path, out: Path, jobs: int, amortised: bool) -> dict:
    from cvnl_lang.compiler.load import load_ir
    from cvnl_lang.train.runner import train_all
    from cvnl_lang.verify.run.job import verify_model

    ir = load_ir(model)
    t0 = time.perf_counter()
    train_all(ir, out, jobs=jobs, progress=False, amortised=amortised)
    train_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    rc = verify_model(model, out, plots=False, estimates=False, console=None, ir=ir, jobs=jobs).exit_code
    verify_s = time.perf_counter() - t1
    manifest = json.loads((out / "train" / "manifest.json").read_text())
    metas = [json.loads((out / "weights" / f"{j['name']}.json").read_text()) for j in manifest["jobs"]]
    return {"ir": ir, "rc": rc, "train_s": train_s, "verify_s": verify_s, "manifest": manifest,
            "train_cpu_s": sum(m["cpu_seconds"] for m in metas)}


def _rows(report: dict) -> dict[str, dict]:
    """The report's step rows by name; a step searched two ways keeps the chosen one."""
    rows: dict[str, dict] = {}
    for row in report["rows"]:
        name = row["step"].split("/")[0]
        if name not in rows or row.get("chosen"):
            rows[name] = row
    return rows


def run_one_neural(args) -> dict:
    import torch
    torch.set_num_threads(1)
    from cvnl_lang.commands.verify import machine_jobs
    from cvnl_lang.generate import vdp_network

    n = args.one
    out = Path(args.out) / f"vdp{n}_neural"
    out.mkdir(parents=True, exist_ok=True)
    model = out / f"vdp{n}.net"
    model.write_text(vdp_network(n, seed=args.seed, density=args.density, neural=True))
    jobs = args.jobs or machine_jobs()
    run = _train_and_verify(model, out / "run", jobs, amortised=not args.independent)
    cert = json.loads((out / "run" / "certificate.json").read_text())
    report = json.loads((out / "run" / "report.json").read_text())
    rows = _rows(report)
    couplings = len({(c["target"], c["source"]) for c in cert["model"]["couplings"]})
    wall = run["train_s"] + run["verify_s"]
    rec = {"subsystems": n, "couplings": couplings, "trained": len(run["manifest"]["jobs"]),
           "warm_started": sum(1 for j in run["manifest"]["jobs"] if j.get("parent")),
           "train_s": round(run["train_s"], 1), "train_cpu_s": round(run["train_cpu_s"], 1),
           "verify_s": round(run["verify_s"], 1), "wall_s": round(wall, 1),
           "wall_per_subsystem_s": round(wall / n, 2), "result": cert["result"], "exit": run["rc"],
           "area": round(report.get("final_total_area") or 0.0, 2),
           "area_quadratic": round(rows["reach(quadratic)"]["total_area"], 2) if "reach(quadratic)" in rows else None,
           "area_isolated_neural": round(rows["isolated(neural)"]["total_area"], 2),
           "peak_rss_mb": _peak_rss_mb(), "jobs": jobs,
           "mode": "independent" if args.independent else "amortised"}
    rec["isolated_neural_by_subsystem"] = rows["isolated(neural)"]["area"]
    rec["warm_started_subsystems"] = [n for j in run["manifest"]["jobs"] if j.get("parent") for n in j["subsystems"]]
    rec["mu"] = {s.name: s.params["mu"] for s in run["ir"].subsystems}
    return rec


def compare_independent(large: dict, k: int, seed: int, out_root: str, jobs: int | None) -> dict:
    """Train k sampled subsystems of the large run from scratch; their isolated certified areas
    against the amortised ones."""
    import torch
    torch.set_num_threads(1)
    from cvnl_lang.commands.verify import machine_jobs

    by_mu: dict[str, str] = {}  # one subsystem per distinct mu, among the warm-started ones
    warm = set(large["warm_started_subsystems"])
    for name, mu in sorted(large["mu"].items(), key=lambda kv: int(kv[0][1:])):
        if name in warm:
            by_mu.setdefault(mu, name)
    names = sorted(random.Random(f"cvnl-compare/{seed}").sample(sorted(by_mu.values()), min(k, len(by_mu))),
                   key=lambda s: int(s[1:]))
    mus = [large["mu"][s] for s in names]
    out = Path(out_root) / f"independent{len(names)}"
    out.mkdir(parents=True, exist_ok=True)
    model = out / "independent.net"
    from cvnl_lang.generate.text import NEURAL_BLOCK
    model.write_text("import oscillators\n\nnetwork independent {\n"
                     f"  param mu = [{', '.join(mus)}]\n"
                     f"  for i in 1..{len(mus)}: subsystem S[i] = VanDerPol(mu = mu[i])\n"
                     "  lyapunov quadratic { Q = identity }\n" + NEURAL_BLOCK +
                     f"  verify {{\n    steps = {NEURAL_BLOCK_STEPS}\n    level_search = uniform\n  }}\n}}\n")
    run = _train_and_verify(model, out / "run", jobs or machine_jobs(), amortised=False)
    report = json.loads((out / "run" / "report.json").read_text())
    independent = _rows(report)["isolated(neural)"]["area"]
    pairs = []
    for i, name in enumerate(names):
        a, b = large["isolated_neural_by_subsystem"][name], independent[f"S{i + 1}"]
        pairs.append({"subsystem": name, "mu": mus[i], "amortised": round(a, 3), "independent": round(b, 3),
                      "ratio": round(a / b, 4)})
    total_a, total_b = sum(p["amortised"] for p in pairs), sum(p["independent"] for p in pairs)
    return {"subsystems": pairs, "ratio_min": min(p["ratio"] for p in pairs),
            "ratio_total": round(total_a / total_b, 4), "independent_train_s": round(run["train_s"], 1),
            "independent_train_cpu_s": round(run["train_cpu_s"], 1)}
