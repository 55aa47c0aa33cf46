"""Benchmark of the independent arb re-check (``cvnlc recheck``) on leaf certificates.

    python benchmarks/recheck_bench.py [OUT] [--jobs N] [--limit N] [--across] [--old N]

OUT: a verification output directory (certificate.json, with the leaves in cache/); every answer
is re-checked in order, one after the other (as ``cvnlc recheck`` did before --across). --limit N stops after N leaves: the answer
that crosses the limit has only its first leaves tested (their leaf tests alone, no cover replay).
Without OUT the benchmark builds its own case (nothing trained): a seeded random 2-30-30-1 tanh
net V on the Van der Pol box [-2.5, 2.5] x [-5.5, 5.5] (mu = 5/4), and the built-in verifier's
``sup`` certificates of queries of the kinds a run asks: sup -V over {V >= c1, grad V . f >= -eps},
sup -V over {x'Px >= q}, sup grad V . f over {c1 <= V <= c2}, sup -V on a box face, sup x_1 over
{V <= c2} (levels from V's sampled quantiles).

--across also re-checks all of them at once, as ``cvnlc recheck`` of a run does now
(``recheck_certificates``: one pool of --jobs workers over the leaves of every certificate), and
prints its wall time beside the one-certificate-after-the-other figure above (each certificate
with its own pool, the re-check before) and their ratio; same leaves, same verdicts.

--old N also runs the scalar evaluator (the per-leaf arb path the re-check used for every leaf
before the batched one; now only its fallback) on N leaves drawn from each certificate, and the
production path on the same leaves, one process each: ms per leaf before and after, same leaves.
The last line is JSON with leaves, leaves_per_s and wall_s.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np
import sympy as sp
from sympy.core.function import AppliedUndef

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cvnl_lang.compiler.obligation import Constraint, NeuralFunction, Obligation  # noqa: E402
from cvnl_lang.verify.arb import deserialize_obligation, recheck_certificate  # noqa: E402
from cvnl_lang.verify.arb import recheck as arb_recheck  # noqa: E402
from cvnl_lang.verify.arb.bundle import bundle_items  # noqa: E402
from cvnl_lang.verify.arb.serialize import parse_frac  # noqa: E402
from cvnl_lang.verify.bnb_format import leaf_boxes, leaf_tests  # noqa: E402

MU = Fraction(5, 4)
EPS = Fraction(1, 10**4)
BOX = (Fraction(5, 2), Fraction(11, 2))


# ---- the built-in case ------------------------------------------------------------------------------

def random_net(seed: int, hidden=(30, 30)) -> NeuralFunction:
    rng = np.random.default_rng(seed)
    x1, x2 = sp.symbols("S1.x1 S1.x2", real=True)
    dims = [2, *hidden, 1]
    layers = tuple((rng.normal(size=(dims[i + 1], dims[i])) / np.sqrt(dims[i]), rng.normal(size=dims[i + 1]) * 0.3)
                   for i in range(len(dims) - 1))
    return NeuralFunction("V_S1", (x1, x2), layers)


def net_values(nf: NeuralFunction, pts: np.ndarray) -> np.ndarray:
    """Float values, only to place the levels of the built-in case."""
    a = pts
    for W, b in nf.layers[:-1]:
        a = np.tanh(a @ W.T + b)
    W, b = nf.layers[-1]
    return (a @ W.T + b)[:, 0]


def built_in_case(seed: int, tol: float):
    """(Obligation with its bound fixed, sup certificate) pairs of the kinds listed above."""
    from cvnl_lang.verify.builtin import sup
    nf = random_net(seed)
    x1, x2 = nf.inputs
    V = nf.applied()
    g = nf.gradient()
    lie = g[0] * (-x2) + g[1] * (x1 - sp.Rational(MU.numerator, MU.denominator) * (1 - x1 ** 2) * x2)
    box = {x1: (-BOX[0], BOX[0]), x2: (-BOX[1], BOX[1])}
    grid = np.stack(np.meshgrid(np.linspace(-2.5, 2.5, 101), np.linspace(-5.5, 5.5, 101)), -1).reshape(-1, 2)
    c1, c2 = (Fraction(float(q)).limit_denominator(1000) for q in np.quantile(net_values(nf, grid), [0.4, 0.6]))
    fns = {"V_S1": nf}
    face = dict(box)
    face[x1] = (BOX[0], BOX[0])
    queries = [
        ("roa", box, (Constraint(V, c1, None), Constraint(lie, -EPS, None)), -V, tol),
        ("incl", box, (Constraint(x1 ** 2 + x1 * x2 / 3 + x2 ** 2 / 4, Fraction(1), None),), -V, tol),
        ("band", box, (Constraint(V, c1, c2),), lie, 10 * tol),
        ("boxcap", face, (), -V, tol),
        ("reach", box, (Constraint(V, None, c2),), x1, tol),
    ]
    out = []
    for name, b, region, goal, qtol in queries:
        ob = Obligation(f"{name}.S1", "neural_roa", (x1, x2), b, region, goal, None, functions=fns)
        t = time.perf_counter()
        s = sup(ob, qtol)
        dt = time.perf_counter() - t
        print(f"  {name:7s} sup <= {s.upper:.6g}: {len(leaf_tests(s.certificate))} leaves ({dt:.1f} s)")
        out.append((ob.with_bound(Fraction(s.upper)), s.certificate))
    return out


# ---- a run's certificate ------------------------------------------------------------------------------

def run_items(out_dir: str):
    path = os.path.join(out_dir, "certificate.json") if os.path.isdir(out_dir) else out_dir
    with open(path, encoding="utf-8") as f:
        data = json.load(f)
    for item in bundle_items(data, os.path.dirname(os.path.abspath(path))):
        if item.get("obligation") is None or item.get("certificate") is None:
            yield item.get("id"), None, None
        else:
            yield item.get("id"), deserialize_obligation(item["obligation"]), item["certificate"]


# ---- timing ---------------------------------------------------------------------------------------------

def is_neural(ob: Obligation, t: int) -> bool:
    expr = ob.goal if t == 0 else ob.region[t - 1].expr
    return bool(expr.atoms(AppliedUndef) or expr.atoms(sp.Derivative))


def leaf_items(cert: dict, limit: int | None = None):
    boxes, tests = leaf_boxes(cert), leaf_tests(cert)
    if limit is not None:
        boxes, tests = boxes[:limit], tests[:limit]
    return [(tuple(float(v) for v in box), int(t)) for box, t in zip(boxes.tolist(), tests.tolist())]


def recheck_all(pairs, jobs: int, limit: int | None):
    """Re-check each (obligation, certificate) in order; (report rows, leaves, wall s, failures)."""
    rows, total, failures = [], 0, 0
    t0 = time.perf_counter()
    for oid, ob, cert in pairs:
        if limit is not None and total >= limit:
            break
        if ob is None:
            rows.append((oid, 0, 0.0, False, "nothing to re-check"))
            failures += 1
            continue
        t = time.perf_counter()
        room = None if limit is None else limit - total
        if cert.get("format") != "cvnl.product/1" and room is not None and room < len(leaf_tests(cert)):
            bound = parse_frac(cert.get("bound"))
            fail, _ = arb_recheck._check_leaves((ob, leaf_items(cert, room), bound, 5))
            ok, n, note = not fail, room, "partial: leaf tests only"
        else:
            ok, details = recheck_certificate(ob, cert, jobs=jobs)
            n, note = details["leaves"], f"{details.get('leaves_scalar', 0)} leaves needed the scalar evaluator"
            if not ok:
                note = "; ".join(details["failures"][:2])
        total += n
        failures += not ok
        rows.append((oid, n, time.perf_counter() - t, ok, note))
    return rows, total, time.perf_counter() - t0, failures


def across_answers(pairs, jobs: int) -> list[bool]:
    """Every certificate's verdict, re-checked in one pool over all their leaves (``cvnlc recheck``)."""
    checkable = [(ob, cert) for _, ob, cert in pairs if ob is not None]
    verdicts = [ok for ok, _ in arb_recheck.recheck_certificates(checkable, jobs=jobs)]
    return verdicts + [False] * (len(pairs) - len(checkable))


def before_after(pairs, count: int, seed: int = 0):
    """ms per leaf of the scalar evaluator (before) and of the production path (after) on the same
    leaves -- ``count`` drawn from each bnb certificate -- one process each; also for the neural ones."""
    rng = np.random.default_rng(seed)
    pool = [(ob, cert) for _, ob, cert in pairs if ob is not None and cert.get("format") != "cvnl.product/1"]
    chosen = {}
    for i, (_, cert) in enumerate(pool):
        items = leaf_items(cert)
        chosen[i] = [items[j] for j in rng.choice(len(items), size=min(count, len(items)), replace=False)]
    # per key ("all" and each obligation id): [cpu s, cpu s on neural leaves, leaves, neural leaves]
    timing: dict = {}
    for i, items in chosen.items():
        ob, cert = pool[i]
        bound = parse_frac(cert.get("bound"))
        bound_arb = arb_recheck._q(bound) if bound is not None else None
        for t in sorted({t for _, t in items}):
            group = [it for it in items if it[1] == t]
            neural = is_neural(ob, t)
            c = time.process_time()
            for box, tt in group:
                arb_recheck._leaf_passes(ob, list(box[0::2]), list(box[1::2]), tt, bound_arb)
            old = time.process_time() - c
            c = time.process_time()
            arb_recheck._check_leaves((ob, group, bound, len(group) + 1))
            new = time.process_time() - c
            for key in ("all", ob.id):
                row = timing.setdefault(key, {"old": [0.0, 0.0, 0, 0], "new": [0.0, 0.0, 0, 0]})
                _add(row["old"], old, len(group), neural)
                _add(row["new"], new, len(group), neural)
    return timing


def _add(acc, seconds, n, neural):
    acc[0] += seconds
    acc[2] += n
    if neural:
        acc[1] += seconds
        acc[3] += n


def _ms(seconds, n):
    return round(1e3 * seconds / n, 3) if n else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", help="a verification output directory (certificate.json and cache/)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes per certificate (default 1)")
    ap.add_argument("--limit", type=int, default=None, help="re-check only the first N leaves")
    ap.add_argument("--across", action="store_true",
                    help="also re-check every certificate at once, in one pool of --jobs workers")
    ap.add_argument("--old", type=int, default=0, metavar="N",
                    help="also time the scalar evaluator and the production path on N leaves of each certificate")
    ap.add_argument("--seed", type=int, default=0, help="the built-in case's network seed")
    ap.add_argument("--tol", type=float, default=1e-3, help="the built-in case's sup tolerance")
    args = ap.parse_args(argv)
    if args.across and args.limit is not None:
        ap.error("--across re-checks every leaf: it does not take --limit")
    if args.out:
        print(f"re-checking {args.out}")
        pairs = list(run_items(args.out))
        case = args.out
    else:
        print(f"built-in case: random 2-30-30-1 tanh net (seed {args.seed}), sup certificates:")
        pairs = [(ob.id, ob, cert) for ob, cert in built_in_case(args.seed, args.tol)]
        case = "built-in"
    cpu0 = time.process_time()
    rows, leaves, wall, failures = recheck_all(pairs, args.jobs, args.limit)
    cpu = time.process_time() - cpu0
    for oid, n, dt, ok, note in rows:
        print(f"  {oid}: {'ok' if ok else 'REJECTED'}, {n} leaves, {dt:.2f} s"
              f"{f', {1e3 * dt / n:.3f} ms/leaf' if n else ''} ({note})")
    print(f"{leaves} leaves in {wall:.2f} s wall with {args.jobs} job(s): {leaves / max(wall, 1e-9):.0f} leaves/s, "
          f"{1e3 * wall * args.jobs / max(leaves, 1):.3f} ms per leaf per core "
          f"(load average {os.getloadavg()[0]:.1f})")
    result = {"case": case, "leaves": leaves, "leaves_per_s": round(leaves / max(wall, 1e-9), 1),
              "wall_s": round(wall, 3), "cpu_s_main": round(cpu, 3), "jobs": args.jobs,
              "ms_per_leaf_core": round(1e3 * wall * args.jobs / max(leaves, 1), 4), "rejected": failures}
    if args.across:
        t0 = time.perf_counter()
        verdicts = across_answers(pairs, args.jobs)
        across = time.perf_counter() - t0
        rejected = sum(not ok for ok in verdicts)
        print(f"all at once, one pool of {args.jobs} worker(s): {across:.2f} s wall; one after the other: "
              f"{wall:.2f} s; ratio {wall / max(across, 1e-9):.2f}x; {rejected} rejected (before: {failures})")
        result.update({"across_wall_s": round(across, 3), "across_ratio": round(wall / max(across, 1e-9), 3),
                       "across_rejected": rejected})
        failures = max(failures, rejected)
    if args.old:
        timing = before_after(pairs, args.old)
        print(f"same {timing['all']['new'][2]} sampled leaves, CPU time: ms per leaf (per neural leaf), "
              "scalar evaluator (before) -> production path (after)")
        for key, row in sorted(timing.items(), key=lambda kv: kv[0] != "all"):
            (so, sno, n, nn), (s, sn, _, _) = row["old"], row["new"]
            print(f"  {key}: {n} leaves ({nn} neural): {_ms(so, n)} ({_ms(sno, nn)}) -> {_ms(s, n)} ({_ms(sn, nn)})")
        (so, sno, n, nn), (s, sn, _, _) = timing["all"]["old"], timing["all"]["new"]
        result.update({"sampled_leaves": n, "old_ms_per_leaf": _ms(so, n), "old_ms_per_neural_leaf": _ms(sno, nn),
                       "new_ms_per_leaf": _ms(s, n), "new_ms_per_neural_leaf": _ms(sn, nn)})
    print(json.dumps(result))
    return 0 if failures == 0 else 2


if __name__ == "__main__":
    sys.exit(main())
