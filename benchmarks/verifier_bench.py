"""Benchmark of the built-in verifier on the isolated neural band condition of a 2x30 Van der Pol
net (mu = 1.25, box [-2.5, 2.5] x [-5.5, 5.5], eps = 1e-4).

    python benchmarks/verifier_bench.py [--weights FILE] [--c1 C1]

--weights: a .pt state_dict (layers.K.weight/bias, final_layer.weight/bias) or .npz (W0, b0, W1, ...).
Without it a STAND-IN net is trained here (seeded, < 60 s; Zubov-style data + PDE fit), clearly not the
paper's training. Steps: the best level c2 = min(certified lower bound of inf{V : V >= c1, dV.f >= -eps},
certified lower bound of min V on the box boundary), then ``prove`` of
"c1 <= V <= c2  =>  dV.f <= -eps" is timed. The last line is JSON with boxes_per_s and band_certify_s.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np
import sympy as sp
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cvnl_lang.compiler.obligation import Constraint, NeuralFunction, Obligation  # noqa: E402
from cvnl_lang.verify.builtin import VerifierOptions, inf_level_violating, min_on_box_boundary, prove  # noqa: E402

MU = 1.25
BOX = (2.5, 5.5)
EPS = Fraction(1, 10**4)


def load_weights(path: str):
    p = Path(path)
    if p.suffix == ".npz":
        z = np.load(p)
        k = 0
        layers = []
        while f"W{k}" in z:
            layers.append((np.asarray(z[f"W{k}"], np.float64), np.asarray(z[f"b{k}"], np.float64)))
            k += 1
        return tuple(layers)
    sd = torch.load(p, map_location="cpu", weights_only=True)
    layers, k = [], 0
    while f"layers.{k}.weight" in sd:
        layers.append((sd[f"layers.{k}.weight"].double().numpy(), sd[f"layers.{k}.bias"].double().numpy()))
        k += 1
    layers.append((sd["final_layer.weight"].double().numpy(), sd["final_layer.bias"].double().numpy()))
    return tuple(layers)


def vdp(x):
    return torch.stack([-x[:, 1], x[:, 0] - MU * (1 - x[:, 0] ** 2) * x[:, 1]], 1)


def train_stand_in(seed: int = 0, seconds: float = 90.0, steps_max: int = 1500):
    """STAND-IN training (not the project's trainer): W = tanh(alpha * int |x|^2 dt) data + Zubov residual."""
    torch.manual_seed(seed)
    alpha, dt, steps = 0.1, 0.02, 1000
    x0 = (torch.rand(3000, 2, dtype=torch.float64) * 2 - 1) * torch.tensor(BOX, dtype=torch.float64)
    x, J = x0.clone(), torch.zeros(3000, dtype=torch.float64)
    alive = torch.ones(3000, dtype=torch.bool)
    for _ in range(steps):   # RK4
        k1 = vdp(x); k2 = vdp(x + dt / 2 * k1); k3 = vdp(x + dt / 2 * k2); k4 = vdp(x + dt * k3)
        J = J + dt * (x ** 2).sum(1)
        x = torch.where(alive[:, None], x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), x)
        alive &= x.abs().max(1).values < 50
        x = torch.where(alive[:, None], x, torch.zeros_like(x))
    W = torch.where(alive, torch.tanh(alpha * J), torch.ones_like(J)).float()
    net = torch.nn.Sequential(torch.nn.Linear(2, 30), torch.nn.Tanh(), torch.nn.Linear(30, 30), torch.nn.Tanh(),
                              torch.nn.Linear(30, 1))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    xd = x0.float()
    t0 = time.perf_counter()
    it = 0
    while time.perf_counter() - t0 < seconds and it < steps_max:   # fixed steps: deterministic
        xc = ((torch.rand(512, 2) * 2 - 1) * torch.tensor(BOX)).requires_grad_(True)
        v = net(xc)[:, 0]
        g, = torch.autograd.grad(v.sum(), xc, create_graph=True)
        f = vdp(xc.double()).float()
        res = (g * f).sum(1) + alpha * (1 - v) * (1 + v) * (xc ** 2).sum(1)
        loss = ((net(xd)[:, 0] - W) ** 2).mean() + (res ** 2).mean() + net(torch.zeros(1, 2))[0, 0] ** 2
        opt.zero_grad(); loss.backward(); opt.step()
        it += 1
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    return tuple((m.weight.detach().double().numpy(), m.bias.detach().double().numpy()) for m in lin), it


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights")
    ap.add_argument("--c1", type=float, default=None,
                    help="inner level (default: above max V on |x| = 0.3 and above every sampled point of the "
                         "disc |x| <= 0.3 where dV.f > -eps)")
    ap.add_argument("--recheck", action="store_true", help="also time the arb re-check of the band certificate")
    ap.add_argument("--train-seconds", type=float, default=90.0, help="safety cap on the stand-in's 1500 steps")
    ap.add_argument("--save-weights", help="write the net used to this .npz file")
    ap.add_argument("--profile", action="store_true", help="cProfile the band prove")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    if args.weights:
        layers, label = load_weights(args.weights), f"weights {args.weights}"
    else:
        t = time.perf_counter()
        layers, iters = train_stand_in(seconds=args.train_seconds)
        torch.set_num_threads(1)
        label = f"STAND-IN net trained here ({iters} Adam steps, {time.perf_counter() - t:.1f} s)"
    print(f"net: {label}")
    if args.save_weights:
        np.savez(args.save_weights, **{f"{k}{i}": a for i, (W, b) in enumerate(layers) for k, a in (("W", W), ("b", b))})
    x1, x2 = sp.symbols("S1.x1 S1.x2", real=True)
    nf = NeuralFunction("V_S1", (x1, x2), layers)
    V = nf.applied()
    g = nf.gradient()
    lie = g[0] * (-x2) + g[1] * (x1 - sp.Rational(5, 4) * (1 - x1 ** 2) * x2)
    box = {x1: (Fraction(-5, 2), Fraction(5, 2)), x2: (Fraction(-11, 2), Fraction(11, 2))}
    fns = {"V_S1": nf}

    def v_num(pts):
        a = torch.tensor(pts, dtype=torch.float64)
        for W, b in layers[:-1]:
            a = torch.tanh(a @ torch.tensor(W).T + torch.tensor(b))
        return (a @ torch.tensor(layers[-1][0]).T + torch.tensor(layers[-1][1]))[:, 0]

    def lie_num(pts):
        X = torch.tensor(pts, dtype=torch.float64, requires_grad=True)
        a = X
        for W, b in layers[:-1]:
            a = torch.tanh(a @ torch.tensor(W).T + torch.tensor(b))
        v = (a @ torch.tensor(layers[-1][0]).T + torch.tensor(layers[-1][1]))[:, 0]
        gr, = torch.autograd.grad(v.sum(), X)
        x, y = X[:, 0].detach(), X[:, 1].detach()
        return (gr[:, 0] * (-y) + gr[:, 1] * (x - MU * (1 - x ** 2) * y)).numpy(), v.detach().numpy()

    th = np.linspace(0, 2 * np.pi, 400)
    c1 = float(v_num(np.stack([0.3 * np.cos(th), 0.3 * np.sin(th)], 1)).max())
    # a net's decrease condition fails in a small neighbourhood of the origin; the band starts above it
    g1, g2 = np.meshgrid(np.linspace(-0.3, 0.3, 301), np.linspace(-0.3, 0.3, 301))
    grid = np.stack([g1.ravel(), g2.ravel()], 1)
    grid = grid[(grid ** 2).sum(1) <= 0.09]
    lv, vv = lie_num(grid)
    near_bad = vv[lv > -float(EPS)]
    if near_bad.size:
        c1 = max(c1, float(near_bad.max()) * 1.5)
    c1 = args.c1 if args.c1 is not None else c1
    c1f = Fraction(c1).limit_denominator(10**6)
    print(f"c1 = {float(c1f):.6f}")
    opts = VerifierOptions(time_limit_s=120.0)
    t = time.perf_counter()
    bnd = min_on_box_boundary(V, (x1, x2), box, fns, tol=1e-3, options=opts)
    t_bnd = time.perf_counter() - t
    t = time.perf_counter()
    for _attempt in range(4):
        lev = inf_level_violating(V, lie, (x1, x2), box, fns, c1f, EPS, tol=1e-3, options=opts)
        if args.c1 is not None or lev.empty or lev.lower > 2 * float(c1f) or not math.isfinite(lev.upper):
            break
        # the decrease condition still fails just above c1 (the net's bad neighbourhood of the origin
        # reaches further): move the inner level above that violation and search again
        c1f = Fraction(max(2 * float(c1f), 1.5 * lev.upper)).limit_denominator(10**6)
        print(f"violation just above c1; c1 -> {float(c1f):.6f}")
    t_lev = time.perf_counter() - t
    print(f"min V on box boundary in [{bnd.lower:.6f}, {bnd.upper:.6f}]  ({t_bnd:.2f} s)")
    print(f"inf violating level in [{lev.lower:.6f}, {lev.upper:.6f}] empty={lev.empty}  ({t_lev:.2f} s, "
          f"{lev.results[0].boxes_processed} boxes)")
    c2 = min(bnd.lower, lev.lower if not lev.empty else bnd.lower)
    c2f = Fraction(c2) - Fraction(1, 10**6)
    print(f"best certified level c2 = {float(c2f):.6f}")
    if c2f <= c1f:
        print("the decrease condition fails just above c1: no band to certify (choose --c1)")
        print(json.dumps({"boxes_per_s": None, "band_certify_s": None, "status": "NO_BAND", "c1": float(c1f),
                          "c2": float(c2f)}))
        return 2
    ob = Obligation("band.S1", "neural_roa", (x1, x2), box, (Constraint(V, lo=c1f, hi=c2f),), lie, -EPS, functions=fns)
    t = time.perf_counter()
    if args.profile:
        import cProfile
        import pstats
        cProfile.runctx("prove(ob, opts)", globals(), {"ob": ob, "opts": opts, "prove": prove}, "/tmp/band.prof")
        pstats.Stats("/tmp/band.prof").sort_stats("tottime").print_stats(25)
    t, tc = time.perf_counter(), time.process_time()
    r = prove(ob, opts)
    band_s, band_cpu = time.perf_counter() - t, time.process_time() - tc
    bps = r.boxes_processed / max(r.time_s, 1e-9)
    print(f"band prove: {r.status} in {band_s:.3f} s, {r.boxes_processed} boxes, {r.leaves} leaves, "
          f"{bps:.0f} boxes/s {r.reason or ''}")
    import os
    # raw throughput: one batch of 8192 small boxes inside the box, both passes (CPU time)
    from cvnl_lang.verify.builtin.evaluator import Evaluator
    ev = Evaluator(ob)
    gen = torch.Generator().manual_seed(0)
    centre = (torch.rand(8192, 2, generator=gen, dtype=torch.float64) * 2 - 1) * torch.tensor(BOX, dtype=torch.float64)
    half = torch.tensor(BOX, dtype=torch.float64) * 2e-3
    tc = time.process_time()
    ev.enclose(centre - half, centre + half, refine_all=True)
    batch_bps = 8192 / max(time.process_time() - tc, 1e-9)
    print(f"batch throughput: {batch_bps:.0f} boxes/s (8192 boxes, interval + affine, CPU time)")
    if args.recheck and r.certificate is not None:
        from cvnl_lang.verify.arb import recheck_certificate
        t = time.perf_counter()
        ok, det = recheck_certificate(ob, r.certificate)
        print(f"arb re-check of {det['leaves']} leaves: {'ok' if ok else 'REJECTED'} in {time.perf_counter() - t:.1f} s")
    print(f"band prove CPU time {band_cpu:.3f} s (one torch thread; load average {os.getloadavg()[0]:.1f})")
    print(json.dumps({"boxes_per_s": round(bps, 1), "band_certify_s": round(band_s, 3),
                      "band_certify_cpu_s": round(band_cpu, 3), "batch_boxes_per_s_cpu": round(batch_bps, 1),
                      "status": r.status,
                      "c1": float(c1f), "c2": float(c2f), "level_search_s": round(t_lev + t_bnd, 3),
                      "net": "weights" if args.weights else "stand-in"}))
    return 0 if r.status == "PROVED" else 2


if __name__ == "__main__":
    sys.exit(main())
