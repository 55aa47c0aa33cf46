"""Reproduce the paper's Table I: densities 3 and 4 x nets 2x20, 2x30, 3x10.

For every configuration: train (or reuse) the neural candidates, run the pipeline, and print the
levels, the paper-style uniform scale, the total certified area and the wall time of every step.
Ends with one JSON line of those figures.

    python benchmarks/table1.py [--configs d3:2x30,d4:2x30] [--weights-root DIR] [--jobs 2] [--no-train]
                                [--coupling-rounds N] [--round-target certified|limit]

Weights are trained once per architecture into WEIGHTS_ROOT/<arch>/ (the subsystems of the two
densities are the same, so both densities share them); training time is reported separately and
excluded from the pipeline time, as in the issue. Each configuration then runs up to N coupling-aware
rounds (``--coupling-rounds N``; default the model's ``coupling_rounds``, 2 for vdp10; 0 reproduces the
one-shot run of the paper) (cvnl_lang/train/coupled.py: its nets fine-tuned for the
interconnection, so they become the configuration's own); its figures gain the area of every round,
the rounds' training and verification times, and ``final_verify_s``, the verification of the final
certificate (the best round's nets; its answers come from the cache of that round's own run).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

ARCHS = {"2x20": [20, 20], "2x30": [30, 30], "3x10": [10, 10, 10]}
PAPER_AREA = {"d3": {"2x20": 57.6, "2x30": 69.0, "3x10": 64.5}, "d4": {"2x20": 0.0, "2x30": 51.3, "3x10": 49.7}}
PAPER_SCALE = {"d3": {"2x20": 0.27, "2x30": 0.33, "3x10": 0.29}, "d4": {"2x20": 0.0, "2x30": 0.23, "3x10": 0.21}}


def with_arch(ir, hidden):
    lys = []
    for ly in ir.lyapunov:
        if ly.kind == "neural":
            ly = dataclasses.replace(ly, settings={**ly.settings, "hidden": list(hidden)})
        lys.append(ly)
    return dataclasses.replace(ir, lyapunov=tuple(lys))


def _coupling_rounds(args, ir, out: Path, wdir: Path, rounds: int) -> dict:
    from cvnl_lang.train.coupled import run_rounds
    from cvnl_lang.verify.run.job import verify_model

    def verify(weights_dir):
        return verify_model(None, out, weights=weights_dir, search=args.search, plots=False, ir=ir, jobs=args.jobs,
                            estimates=False).exit_code

    history, best = run_rounds(ir, out, rounds=rounds, weights=wdir, jobs=args.jobs,
                               verify=verify, options={"target": args.round_target}, progress=False)
    t = time.perf_counter()
    rc = verify(best.weights)
    return {"exit": rc, "final_round": best.round, "final_verify_s": time.perf_counter() - t,
            "train_s": sum(r.train_s for r in history), "verify_s": sum(r.verify_s for r in history),
            "history": [{"round": r.round, "area": r.area, "result": r.result, "train_s": r.train_s,
                         "verify_s": r.verify_s} for r in history]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--configs", default="d3:2x20,d3:2x30,d3:3x10,d4:2x20,d4:2x30,d4:3x10")
    ap.add_argument("--weights-root", default="out/table1/weights")
    ap.add_argument("--out", default="out/table1")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--search", default="both")
    ap.add_argument("--coupling-rounds", type=int,
                    help="rounds of coupling-aware fine-tuning (default: the model's coupling_rounds; 0: none)")
    ap.add_argument("--round-target", choices=["certified", "limit"], default="certified")
    ap.add_argument("--no-train", action="store_true",
                    help="verify with the nets already in WEIGHTS_ROOT's run_<arch>/weights, whatever their hash "
                         "(e.g. trained by an earlier template whose training code was the same)")
    args = ap.parse_args(argv)

    import torch
    torch.set_num_threads(1)
    from cvnl_lang.semantics import load_model
    from cvnl_lang.train.coupled import declared_rounds
    from cvnl_lang.train.runner import train_all
    from cvnl_lang.verify.run.job import verify_model

    figures = []
    trained: dict[str, float] = {}
    for cfg in args.configs.split(","):
        density, arch = cfg.split(":")
        ir = with_arch(load_model(f"examples/vdp10/vdp10_{density}.net"), ARCHS[arch])
        rounds_wanted = declared_rounds(ir) if args.coupling_rounds is None else args.coupling_rounds
        wdir = Path(args.weights_root) / arch
        if args.no_train:
            wdir = wdir.parent / f"run_{arch}" / "weights"
            if not wdir.is_dir():
                ap.error(f"--no-train: {wdir} does not exist")
        elif arch not in trained:
            t = time.perf_counter()
            train_all(ir, wdir.parent / f"run_{arch}", jobs=args.jobs, progress=False)
            src = wdir.parent / f"run_{arch}" / "weights"
            wdir = src
            trained[arch] = time.perf_counter() - t
        else:
            wdir = wdir.parent / f"run_{arch}" / "weights"
        out = Path(args.out) / f"{density}_{arch}"
        t = time.perf_counter()
        rc = verify_model(None, out, weights=wdir, search=args.search, plots=False, ir=ir, jobs=args.jobs,
                          estimates=bool(rounds_wanted and args.round_target == "limit")).exit_code
        wall = time.perf_counter() - t
        rounds = None
        if rounds_wanted:
            rounds = _coupling_rounds(args, ir, out, wdir, rounds_wanted)
            rc = rounds.pop("exit")
        rep = json.loads((out / "report.json").read_text())
        steps = {r["step"]: {"ok": r.get("ok", True), "scale": r.get("scale"), "total_area": r.get("total_area"),
                             "wall_s": r.get("wall_s"), "levels": r.get("levels")} for r in rep["rows"]}
        fig = {"config": cfg, "exit": rc, "result": rep["result"], "total_area": rep["final_total_area"],
               "paper_area": PAPER_AREA[density][arch], "paper_scale": PAPER_SCALE[density][arch],
               "pipeline_wall_s": wall, "training_wall_s": trained.get(arch), "steps": steps}
        if rounds is not None:
            fig["rounds"] = rounds
        figures.append(fig)
        print(f"{cfg}: {rep['result']}, total certified area {rep['final_total_area']:.1f} "
              f"(paper {PAPER_AREA[density][arch]}), pipeline {wall:.0f} s")
        if rounds is not None:
            print("    rounds: " + ", ".join(f"{r['round']}: {r['area']:.1f}" for r in rounds["history"])
                  + f"; final round {rounds['final_round']}, its verification {rounds['final_verify_s']:.0f} s, "
                    f"rounds' training {rounds['train_s']:.0f} s + verification {rounds['verify_s']:.0f} s")
        for name, s in steps.items():
            sc = "–" if s["scale"] is None else f"{s['scale']:.3f}"
            ar = "–" if s["total_area"] is None else f"{s['total_area']:.1f}"
            print(f"    {name:34s} ok={s['ok']!s:5s} scale={sc:7s} area={ar:7s} wall={s['wall_s'] or 0:.1f}s")
        sys.stdout.flush()
    print(json.dumps({"table1": figures}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
