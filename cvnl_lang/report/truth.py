"""How far the certificate is from the truth: simulation estimates beside the certified sets,
never part of the certificate (nothing here is a proof).

Per subsystem i, on node grids of its domain box:

- the **isolated region of attraction** of x_i' = f_i(x_i) (couplings off): every grid point is
  integrated at once (classical RK4 in numpy); a point converges if its trajectory enters a small
  ball about the origin (CAPTURE x the smallest half-width of the box) within the horizon and
  never leaves the box scaled by ESCAPE about its centre (the field is defined everywhere, and
  the box's own corners may leave it on their way in: toy2's damped oscillator does). Its measure
  sums the nodes that converge, each weighing its share of the grid's cells (the trapezoid rule:
  the whole grid is the box measure: length, area or volume).
- the **compositional limit** (1-D and 2-D subsystems): a product set R_1 x ... x R_N each of
  whose factors is robustly attracting for its subsystem while the neighbours stay in theirs,
  the kind of set a certificate of this kind could at best reach. R_i(R) = the points of the
  isolated region that, under the worst input the neighbours can send from their R_j (chosen at
  each step among sampled points of R_j: the extremes of each state the coupling reads, the
  origin and a few random points, the one that most increases x^T P_i x), stay within the
  escape box for the first half of the horizon and then, inputs off (the neighbours have
  converged), converge: pass the isolated test, over its whole horizon, from where they are
  (only the horizon's rest would be too short for a slowly decaying subsystem). The map
  R -> R(R) is antitone (larger neighbours give smaller robust sets), so its Jacobi iterates
  from the isolated regions alternate; R ∩ R(R) is always self-consistent (each factor robust
  against the others), and the report gives the last of these when the areas settle
  (< AREA_TOL), the iterates repeat (a 2-cycle), or after ROUNDS rounds. 3-D subsystems get
  the isolated estimate only; above 3-D, a note.

Fields and couplings are the derivation's sympy objects (never user text), lambdified.
"""
from __future__ import annotations

import math
import time

import numpy as np
import sympy as sp

GRID = {1: 2001, 2: 121, 3: 41}   # nodes per axis of the isolated estimate, up to FULL_GRID subsystems;
FULL_GRID = 10                    # in larger networks 2-D and 3-D grids are coarser, so that the
MIN_SIDE = {2: 31, 3: 15}         # estimate's time (the benchmarks' too) stays about that of ten
LIMIT_STRIDE = {1: 4, 2: 2}       # the limit uses every k-th node of that grid
ESCAPE = 3.0
# The limit's trajectories must stay in the box itself: a certified set lies in its subsystem's box
# and is invariant, so a point whose (disturbed) trajectory leaves the box is in no certificate.
LIMIT_ESCAPE = 1.0
CAPTURE = 1e-2
DT = 0.05
HORIZON = (10.0, 40.0)            # clipped 10 / (slowest linear decay rate)
ROUNDS = 10
BUDGET_S = 20.0                   # a run's estimates stop here: what is left gets a note, not a number
AREA_TOL = 0.01
RANDOM_SAMPLES = 4
SEED = 0
CHECK = 5                         # steps between the capture and escape tests (they cost as much as a step)

METHOD = ("simulation estimate (not certified): vectorised RK4 (step {dt:g}, horizon 10 / the slowest "
          "linear decay rate, clipped to [{h0:g}, {h1:g}]) from every node of a grid of the domain "
          "box; converged = enters a ball of radius {cap:g} x the smallest half-width about the "
          "origin and never leaves the box scaled by {esc:g} about its centre; measure: the "
          "converged nodes, each weighing its share of the grid cells")
LIMIT_METHOD = ("simulation estimate (not certified): Jacobi value iteration from the isolated "
                "estimates; a node is in R_i if, under bang-bang worst inputs (at each step the "
                "sampled neighbour state of R_j that most increases x^T P_i x; samples: extremes "
                "of each state the coupling reads, the origin, {rs} random points) for the first "
                "half of the horizon and none after, it converges (the isolated test, whole "
                "horizon, from its state then), never leaving its box (a certified set lies in "
                "the box and is invariant); reported: R ∩ R(R) (each factor robust against "
                "the others) when the areas settle (< {tol:.0%}), the "
                "iterates repeat, or after {rounds} rounds")


def _lambdify_rows(args, rows):
    f = sp.lambdify(list(args), list(rows), modules="numpy")

    def call(cols, m):
        return np.stack([np.broadcast_to(np.asarray(v, dtype=float), (m,)) for v in f(*cols)], axis=1)
    return call


def _field(symbols, f):
    call = _lambdify_rows(symbols, f)
    return lambda X: call([X[:, k] for k in range(X.shape[1])], X.shape[0])


class _Sub:
    """One subsystem's box, field and simulation settings."""

    def __init__(self, sub, sd):
        self.name, self.dim = sub.name, len(sub.states)
        self.lo = np.array([float(st.lo) for st in sub.states])
        self.hi = np.array([float(st.hi) for st in sub.states])
        self.symbols = list(sd.symbols)
        self.field = _field(self.symbols, sd.f)
        self.P = np.array(sd.P_float, dtype=float)
        centre, half = (self.lo + self.hi) / 2, (self.hi - self.lo) / 2
        self.centre, self.inv_half = centre, 1.0 / half
        self.capture = CAPTURE * float(np.min(half))
        eig = np.linalg.eigvals(np.array(sd.A.tolist(), dtype=float))
        rate = -float(np.max(eig.real))
        self.T = float(np.clip(10.0 / rate, *HORIZON)) if rate > 0 else HORIZON[1]
        self.dt = DT
        self.steps = int(math.ceil(self.T / self.dt))

    def grid(self, side: int):
        axes = [np.linspace(a, b, side) for a, b in zip(self.lo, self.hi)]
        mesh = np.meshgrid(*axes, indexing="ij")
        return axes, np.stack([m.ravel() for m in mesh], axis=1)

    def rk4(self, Y, w=None):
        dt, f = self.dt, self.field
        if w is None:
            k1 = f(Y); k2 = f(Y + 0.5 * dt * k1); k3 = f(Y + 0.5 * dt * k2); k4 = f(Y + dt * k3)
        else:  # the input held over the step
            k1 = f(Y) + w; k2 = f(Y + 0.5 * dt * k1) + w; k3 = f(Y + 0.5 * dt * k2) + w
            k4 = f(Y + dt * k3) + w
        return Y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def escaped(self, Y, escape=ESCAPE):
        """Rows outside the box scaled by ``escape``, or not finite (a NaN compares false)."""
        with np.errstate(invalid="ignore"):
            return ~(np.max(np.abs((Y - self.centre) * self.inv_half), axis=1) <= escape)

    def converges(self, X0, steps=None, escape=ESCAPE):
        """Which rows of X0 converge with the couplings off, never leaving the box scaled by
        ``escape`` (integration stops per point as soon as it is captured or escapes)."""
        out = np.zeros(X0.shape[0], dtype=bool)
        act = np.flatnonzero(~self.escaped(X0, escape))
        X = X0[act]
        with np.errstate(all="ignore"):
            for k in range(self.steps if steps is None else steps):
                if act.size == 0:
                    break
                if k % CHECK == 0:
                    caught = np.einsum("ij,ij->i", X, X) < self.capture ** 2
                    out[act[caught]] = True
                    keep = ~caught & ~self.escaped(X, escape)
                    X, act = X[keep], act[keep]
                X = self.rk4(X)
            keep = ~self.escaped(X, escape)
            X, act = X[keep], act[keep]
            if act.size:
                out[act[np.einsum("ij,ij->i", X, X) < self.capture ** 2]] = True
        return out

    def converges_disturbed(self, X0, sources, escape=LIMIT_ESCAPE):
        """Which rows of X0 stay in the box scaled by ``escape`` under the worst sampled inputs for
        the first half of the horizon and then, inputs off, converge (the isolated test from where
        they are); sources: [(G(Xi, Xj) -> inputs, samples of x_j (K, d_j))]."""
        alive = ~self.escaped(X0, escape)
        X = X0.copy()
        half = self.steps // 2
        with np.errstate(all="ignore"):
            for k in range(half):
                idx = np.flatnonzero(alive)
                if idx.size == 0:
                    break
                Y = X[idx]
                grad = Y @ (self.P + self.P.T)  # ∇(x^T P x): the input's effect on the proxy
                w = np.zeros_like(Y)
                for G, S in sources:
                    m, K = Y.shape[0], S.shape[0]
                    Gv = G(np.repeat(Y, K, axis=0), np.tile(S, (m, 1))).reshape(m, K, -1)
                    best = np.argmax(np.nan_to_num(np.einsum("mkd,md->mk", Gv, grad), nan=np.inf), axis=1)
                    w += Gv[np.arange(m), best]
                Y = self.rk4(Y, w)
                X[idx] = Y
                if k % CHECK == CHECK - 1:
                    alive[idx] = ~self.escaped(Y, escape)
        out = np.zeros(X0.shape[0], dtype=bool)
        idx = np.flatnonzero(alive)
        # Inputs off, the end state must pass the isolated test itself, over its whole horizon.
        # Only the horizon's rest (steps - half) is too short where the decay is slow (the horizon
        # is clipped at HORIZON[1]): the worst inputs keep a lightly damped state ringing at an
        # amplitude of about |input| / damping, which then decays too little to reach the capture
        # ball in time, and even a tiny coupling emptied R_i (a swing machine with w/m = 0.05: 0.02
        # of an isolated 12.08). converges() drops any that escaped since the last check.
        if idx.size:
            out[idx] = self.converges(X[idx], escape=escape)
        return out


def grid_side(dim: int, subsystems: int) -> int:
    """Nodes per axis for a ``dim``-D subsystem of a network of ``subsystems``: GRID, or in larger
    networks as many nodes in all as FULL_GRID subsystems would have (odd, so the limit's
    every-other-node grid keeps the box's edges)."""
    if dim == 1 or subsystems <= FULL_GRID:
        return GRID[dim]
    side = max(MIN_SIDE[dim], int(GRID[dim] * (FULL_GRID / subsystems) ** (1 / dim)))
    return side if side % 2 else side + 1


def _mask_measure(axes, mask) -> float:
    """The measure of the grid set ``mask``: each node weighs its share of the cells around it
    (the trapezoid rule: half a cell per boundary node and axis), so the whole grid is the box."""
    w = np.ones(1)
    for a in axes:
        h = np.diff(a)
        wa = np.concatenate([[h[0] / 2], (h[:-1] + h[1:]) / 2, [h[-1] / 2]]) if a.size > 1 else np.ones(1)
        w = np.multiply.outer(w, wa).ravel()
    return float(w[mask.ravel()].sum())


def _mask_box(axes, mask) -> dict | None:
    """The bounding box of the grid set ``mask`` grown by one grid step (within the axes' range):
    {"lower": [...], "upper": [...]}, or None for an empty set."""
    grid = np.asarray(mask).reshape([len(a) for a in axes])
    if not grid.any():
        return None
    lower, upper = [], []
    for k, a in enumerate(axes):
        hit = np.nonzero(grid.any(axis=tuple(i for i in range(len(axes)) if i != k)))[0]
        lower.append(float(a[max(hit[0] - 1, 0)]))
        upper.append(float(a[min(hit[-1] + 1, len(a) - 1)]))
    return {"lower": lower, "upper": upper}


def _coupling(cd, tsyms, ssyms):
    call = _lambdify_rows(list(tsyms) + list(ssyms), cd.G)
    dt = len(tsyms)

    def G(Xi, Xj):
        return call([Xi[:, k] for k in range(dt)] + [Xj[:, k] for k in range(Xj.shape[1])], Xi.shape[0])
    return G


def _samples(points, mask, read, rng) -> np.ndarray:
    """Points of the set {points[mask]}: for each coordinate in ``read`` its minimiser and
    maximiser, the set's node nearest the origin and RANDOM_SAMPLES others (from ``rng``)."""
    P = points[mask]
    if P.shape[0] == 0:
        return np.zeros((1, points.shape[1]))
    rows = []
    for k in read:
        rows += [int(np.argmin(P[:, k])), int(np.argmax(P[:, k]))]
    rows.append(int(np.argmin(np.einsum("ij,ij->i", P, P))))
    rows += list(rng.choice(P.shape[0], size=min(RANDOM_SAMPLES, P.shape[0]), replace=False))
    return P[sorted(set(rows))]


def _twin_key(s: _Sub, sd) -> tuple:
    """Equal for subsystems equal up to names (their estimates are computed once)."""
    canon = {x: sp.Symbol(f"_t{k}") for k, x in enumerate(sd.symbols)}
    return (tuple(sp.srepr(e.xreplace(canon)) for e in sd.f), tuple(s.lo), tuple(s.hi))


def estimate(ctx, certified: dict) -> dict:
    """The estimates of report.json's ``truth_estimates``: per subsystem, the certified measure
    (from ``certified``, name -> measure), the estimated isolated region of attraction and the
    estimated compositional limit, and their ratios; under "_masks" the converged grid sets for
    the plots (``public`` leaves them out of the JSON)."""
    t0 = time.perf_counter()
    names = [s.name for s in ctx.ir.subsystems]
    der = ctx.der
    from cvnl_lang.report.measure import measure_name
    out = {n: {"dimension": len(ctx.ir.subsystem(n).states),
               "measure": measure_name(len(ctx.ir.subsystem(n).states)), "certified": float(certified.get(n, 0.0)),
               "isolated": None, "limit": None, "notes": []} for n in names}
    subs: dict[str, _Sub] = {}
    iso: dict[str, tuple] = {}   # name -> (axes, points, mask)
    twins: dict = {}
    for n in names:
        sub, sd = ctx.ir.subsystem(n), der.subsystems.get(n)
        if time.perf_counter() - t0 > BUDGET_S:
            out[n]["notes"].append(f"no estimate: the estimates' time budget ({BUDGET_S:g} s) was spent")
            continue
        if sd is None:
            out[n]["notes"].append("no derivation for this subsystem")
            continue
        if len(sub.states) > 3:
            out[n]["notes"].append(f"{len(sub.states)}-D: no simulation estimate (above 3-D)")
            continue
        try:
            s = _Sub(sub, sd)
            side = grid_side(s.dim, len(names))
            axes, pts = s.grid(side)
            with np.errstate(all="ignore"):
                bad = int(np.count_nonzero(~np.isfinite(s.field(pts)).all(axis=1)))
            if bad:  # such nodes count as escaping; the note says so
                out[n]["notes"].append(f"the field is not finite at {bad} grid nodes (counted as not converging)")
            key = _twin_key(s, sd)
            mask = twins.get(key)
            if mask is None:
                mask = twins[key] = s.converges(pts)
        except Exception as e:  # noqa: BLE001 - an estimate never stops the report
            out[n]["notes"].append(f"isolated estimate failed: {type(e).__name__}: {e}")
            continue
        subs[n], iso[n] = s, (axes, pts, mask)
        out[n]["isolated"] = {"value": _mask_measure(axes, mask), "grid": " x ".join([str(side)] * s.dim),
                              "horizon": s.T, "dt": s.dt}
    _limit(ctx, names, subs, iso, out, t0)
    rows = {}
    for n in names:
        r = out[n]
        c = r["certified"]
        ti = r["isolated"]["value"] if r["isolated"] else None
        tl = r["limit"]["value"] if r["limit"] else None
        rows[n] = {**r, "certified_over_isolated": (c / ti) if ti else None,
                   "certified_over_limit": (c / tl) if tl else None}
    total = {"certified": sum(r["certified"] for r in rows.values())}
    for k in ("isolated", "limit"):
        have = [r[k]["value"] for r in rows.values() if r[k]]
        total[k] = sum(have) if len(have) == len(names) else None
    total["certified_over_isolated"] = total["certified"] / total["isolated"] if total["isolated"] else None
    total["certified_over_limit"] = total["certified"] / total["limit"] if total["limit"] else None
    masks = {n: {"isolated": iso[n], "limit": out[n].pop("_limit_mask", None)} for n in iso}
    for r in rows.values():
        r.pop("_limit_mask", None)
    return {"estimate": True,
            "method": METHOD.format(dt=DT, h0=HORIZON[0], h1=HORIZON[1], cap=CAPTURE, esc=ESCAPE),
            "limit_method": LIMIT_METHOD.format(rs=RANDOM_SAMPLES, tol=AREA_TOL, rounds=ROUNDS),
            "subsystems": rows, "total": total, "wall_s": time.perf_counter() - t0, "_masks": masks}


def _limit(ctx, names, subs, iso, out, t0: float) -> None:
    der = ctx.der
    lim = {}   # name -> (axes, points, isolated mask on the limit grid)
    for n in names:
        if n not in subs:
            continue
        s = subs[n]
        if s.dim not in LIMIT_STRIDE:
            out[n]["notes"].append(f"{s.dim}-D: no compositional-limit estimate (1-D and 2-D only)")
            continue
        k = LIMIT_STRIDE[s.dim]
        axes, _pts, mask = iso[n]
        sub_axes = [a[::k] for a in axes]
        shape = tuple(len(a) for a in axes)
        sl = tuple(slice(None, None, k) for _ in axes)
        m = mask.reshape(shape)[sl].ravel().copy()  # the isolated mask may be a twin's
        mesh = np.meshgrid(*sub_axes, indexing="ij")
        pts = np.stack([g.ravel() for g in mesh], axis=1)
        idx = np.flatnonzero(m)
        m[idx] = s.converges(pts[idx], escape=LIMIT_ESCAPE)  # in the box all the way (LIMIT_ESCAPE)
        lim[n] = (sub_axes, pts, m)
    incoming: dict[str, list] = {n: [] for n in lim}
    for (t, src), cd in der.couplings.items():
        if t not in lim:
            continue
        if src not in lim and src not in iso:
            out[t]["notes"].append(f"compositional limit skipped: source {src} has no estimate")
            lim.pop(t)
            incoming.pop(t, None)
            continue
        try:
            G = _coupling(cd, der.subsystems[t].symbols, der.subsystems[src].symbols)
        except Exception as e:  # noqa: BLE001
            out[t]["notes"].append(f"compositional limit skipped: coupling {t} <- {src}: {type(e).__name__}: {e}")
            lim.pop(t)
            incoming.pop(t, None)
            continue
        ssyms = list(der.subsystems[src].symbols)
        read = [k for k, x in enumerate(ssyms) if x in set().union(*[e.free_symbols for e in cd.G])]
        incoming[t].append((src, G, read))
    if not lim:
        return
    R = {n: lim[n][2].copy() for n in lim}
    before = None                 # the iterate of the previous round (a 2-cycle ends the iteration)
    memo: dict = {}               # R_i(R) by the source sets it depends on: unchanged sources, same set
    rounds, S, settled = 0, dict(R), False
    for rounds in range(1, ROUNDS + 1):
        new = {}
        for n in lim:
            _axes, pts, m0 = lim[n]
            if not incoming.get(n):
                new[n] = m0.copy()
                continue
            source_sets = [(lim[src][1], R[src]) if src in lim else (iso[src][1], iso[src][2])
                           for src, _G, _read in incoming[n]]
            key = (n,) + tuple(m.tobytes() for _p, m in source_sets)
            if key in memo:
                new[n] = memo[key]
                continue
            sources = [(G, _samples(spts, smask, read, np.random.default_rng(SEED)))
                       for (_src, G, read), (spts, smask) in zip(incoming[n], source_sets)]
            mask = np.zeros_like(m0)
            idx = np.flatnonzero(m0)
            try:
                mask[idx] = subs[n].converges_disturbed(pts[idx], sources)
            except Exception as e:  # noqa: BLE001
                out[n]["notes"].append(f"compositional limit failed: {type(e).__name__}: {e}")
                mask[:] = False
            new[n] = memo[key] = mask
        S = {n: R[n] & new[n] for n in lim}
        settled = all(abs(new[n].mean() - R[n].mean()) <= AREA_TOL * max(R[n].mean(), 1e-12) for n in lim)
        cycle = before is not None and all(np.array_equal(new[n], before[n]) for n in lim)
        before, R = R, new
        if settled or cycle:
            settled = True
            break
        if time.perf_counter() - t0 > BUDGET_S:  # the limit so far: each round is itself self-consistent
            for n in lim:
                out[n]["notes"].append(f"compositional limit: stopped after {rounds} rounds (time budget)")
            break
    for n in lim:
        axes = lim[n][0]
        out[n]["limit"] = {"value": _mask_measure(axes, S[n]),
                           "grid": " x ".join(str(len(a)) for a in axes), "rounds": rounds,
                           "settled": settled, "box": _mask_box(axes, S[n])}
        out[n]["_limit_mask"] = (axes, S[n])


def public(est: dict) -> dict:
    """The JSON part of an estimate (the masks stay out)."""
    return {k: v for k, v in est.items() if not k.startswith("_")}
