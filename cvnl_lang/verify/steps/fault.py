"""Certified critical-clearing-time bounds from the network certificate.

A fault changes the dynamics to a fault-on system x' = F(x) while it lasts; when it is cleared the
post-fault system (the certified model) takes over. The network certificate's set
R = {x in D : V(x) <= c} is a region of attraction of the post-fault system. Along the fault-on
system, V' = ∇V · F is a sum of local pieces, each in one subsystem's or one pair's variables:

    node i:      ∇S_i · F_i                                  over D_i
    pair {a,b}:  ∇S_a · G^F_ab + ∇S_b · G^F_ba + ∇U_e · (F_a, F_b)   over D_a × D_b

(U_e reads positions only, and no fault-on coupling may write them, so ∇U_e · x' involves only a and
b.) Each sup is taken where R can be: inside the box and where every storage the piece involves is
at most c (V >= S_i and V >= U_e on D, so R lies in {S_i <= c} and {U_e <= c}). With M the sum of
the pieces' certified sups over {S_i <= v}, V' <= M(v) wherever V <= v in D; and x cannot leave D
before V reaches c (V > c on D's boundary). With levels 0 = v_0 < v_1 < ... < v_K = c the state
needs at least (v_k - v_{k-1}) / M(v_k) to climb from v_{k-1} to v_k, so a fault cleared before

    t* = Σ_k (v_k - v_{k-1}) / M(v_k)

leaves the state in R, which the post-fault system carries to the origin: t* is a certified lower
bound of the critical clearing time (a level with M(v_k) <= 0 is never crossed: no finite bound is
needed). The levels are c (k/K)²: near the operating point V' grows like sqrt(V), and these levels
follow it. The fault starts at the operating point, x_pre = 0, V = 0 (a fault that clears itself:
the post-fault network is the pre-fault one).

The plain sum of sups lets every piece sit at its worst point at once, though on {V <= v} the
storages share v. A multiplier mu >= 0 takes that into account: each S_i and each U_e is carried by
exactly one piece (node i carries S_i, the pair of edge e carries U_e), the carried storages s_p sum
to V, so on {V <= v}

    V' = mu V + Σ_p (h_p - mu s_p) <= mu v + Σ_p sup (h_p - mu s_p) = M(v)

(for a velocity term a v_i under M_i v_i² / 2 <= v this is Cauchy–Schwarz's sqrt(2 v Σ a_i² / M_i)
instead of Σ |a_i| sqrt(2 v / M_i)). mu_k is chosen per level on grid estimates; mu = 0 is the plain
sum.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import sympy as sp

from cvnl_lang import progress
from cvnl_lang.compiler.obligation import Constraint
from cvnl_lang.compiler.passes.network_queries import KIND
from cvnl_lang.compiler.passes.queries import query
from cvnl_lang.verify.contract import Answer

LEVELS = 6    # K: the bands of the comparison bound (each costs one sup per piece)
# the sups' gap, relative to each piece's size on its box (a grid estimate): each M_k is a sum of
# certified upper bounds, so a 1% gap lowers t* by at most about 1%, and a pair's constrained
# 4-variable sup needs a fraction of the leaves an absolute 1e-2 gap took (ieee9: 60-80 thousand)
SUP_TOL = 1e-2


def band_id(piece_id: str, name: str, k: int) -> str:
    """fault.<name>.node.G1 at level k: fault.<name>.v<k>.node.G1."""
    return f"fault.{name}.v{k}.{piece_id[len(f'fault.{name}.'):]}"


def band_levels(c: Fraction, count: int = LEVELS) -> list[Fraction]:
    return [c * Fraction(k * k, count * count) for k in range(1, count + 1)]


@dataclass
class FaultBound:
    name: str
    file: str
    ok: bool
    sup_total: Fraction | None = None      # M(c): the sups' sum on the whole set
    cct_bound: Fraction | None = None      # None with ok: V does not grow during the fault (no finite bound)
    levels: list = field(default_factory=list)     # v_1 .. v_K
    multipliers: list = field(default_factory=list)   # mu_1 .. mu_K (M_k = mu_k v_k + the sups at mu_k)
    sups: list = field(default_factory=list)       # M(v_1) .. M(v_K)
    entries: list = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    compared: bool = False                 # the comparison bound was computed (levels, sups, multipliers)
    comparison: Fraction | None = None     # its t* (None with compared and ok: V does not grow)
    enclosure: object = None               # fault_enclosure.EnclosureBound, when computed
    method: str = ""                       # which argument gave cct_bound

    @property
    def unbounded(self) -> bool:
        return self.ok and self.cct_bound is None


def fault_field(fault_ir) -> tuple[dict, dict]:
    """({subsystem: F_i}, {(target, source): G^F}) of a fault-on IR, as sympy column vectors."""
    from cvnl_lang.compiler.symbolic import subsystem_field, to_sympy
    fields = {s.name: subsystem_field(s) for s in fault_ir.subsystems}
    couplings: dict = {}
    for c in fault_ir.couplings:
        sub = fault_ir.subsystem(c.target)
        G = couplings.setdefault((c.target, c.source), sp.zeros(len(sub.states), 1))
        G[sub.state_names.index(c.state), 0] += to_sympy(c.expr)
    return fields, couplings


def _same_states(ir, fault_ir) -> str | None:
    main = {s.name: s.state_names for s in ir.subsystems}
    other = {s.name: s.state_names for s in fault_ir.subsystems}
    if main != other:
        return "its subsystems and states are not the post-fault model's"
    return None


def pieces(network, fault_ir, name: str) -> list[tuple[str, sp.Expr, tuple, dict]]:
    """[(id, expression, variables, box)]: the local pieces of V' along the fault-on system."""
    att, st = network.attempt, network.structure
    S = att.faces          # the storages S_i, as certified
    fields, couplings = fault_field(fault_ir)
    symbols = {n: node.symbols for n, node in st.nodes.items()}
    written = {symbols[t][k] for (t, _), G in couplings.items() for k in range(G.rows) if sp.expand(G[k]) != 0}
    edges = {frozenset((e.a, e.b)): e for e in st.edges}
    for e in st.edges:
        clash = sorted(str(x) for x in e.storage.free_symbols & written)
        if clash:
            raise ValueError(f"a fault-on coupling writes {', '.join(clash)}, which the edge storage {e.a}–{e.b} reads")

    def grad_dot(V, n, vec):
        return sum((sp.diff(V, x) * vec[k] for k, x in enumerate(symbols[n])), sp.Integer(0))

    out = []
    for n in st.nodes:
        h = sp.expand(grad_dot(S[n], n, fields[n]))
        out.append((f"fault.{name}.node.{n}", h, [S[n]], S[n]))
    pairs = sorted({tuple(sorted(p)) for p in couplings} | {tuple(sorted(p)) for p in edges})
    for a, b in pairs:
        h = sp.Integer(0)
        for t, s in ((a, b), (b, a)):
            if (t, s) in couplings:
                h += grad_dot(S[t], t, couplings[(t, s)])
        e = edges.get(frozenset((a, b)))
        within = [S[a], S[b]]
        carried = sp.Integer(0)
        if e is not None:
            h += grad_dot(e.storage, a, fields[a]) + grad_dot(e.storage, b, fields[b])
            within.append(e.storage)
            carried = e.storage
        out.append((f"fault.{name}.pair.{a}.{b}", sp.expand(h), within, carried))
    box = {v: r for per in att.boxes.values() for v, r in per.items()}
    order = [v for n in st.nodes for v in symbols[n]]
    return [Part(id_, h, within, carried, order, box) for id_, h, within, carried in out]


@dataclass
class Part:
    """One piece of V' along the fault-on system (``h``), the storage it carries in the multiplier's
    term (each S_i and U_e is carried by exactly one piece, so the carried storages sum to V) and
    the storages that bound its variables on {V <= v}."""
    id: str
    h: sp.Expr
    within: list
    carried: sp.Expr
    order: list
    box: dict

    def at(self, mu: Fraction) -> tuple[sp.Expr, tuple, dict, list]:
        """(goal h - mu * carried, its variables, their box, the region's storages)."""
        goal = sp.expand(self.h - sp.Rational(mu.numerator, mu.denominator) * self.carried) if mu else self.h
        variables = tuple(v for v in self.order if v in goal.free_symbols)
        # a storage bounds the piece's variables only when it reads no other variable
        region = [W for W in self.within if W.free_symbols and W.free_symbols <= set(variables)]
        return goal, variables, {v: self.box[v] for v in variables}, region


def comparison_bound(ctx, network, fault: dict) -> FaultBound:
    """The comparison bound t* of one fault (``fault``: an entry of the model's ``faults``)."""
    from cvnl_lang.compiler.ir import SystemIR
    t0 = time.perf_counter()
    name = fault["name"]
    res = FaultBound(name, fault.get("file", ""), False)
    fault_ir = SystemIR.from_json(fault["model"])
    why = _same_states(ctx.ir, fault_ir)
    if why is None:
        try:
            parts = pieces(network, fault_ir, name)
        except ValueError as e:
            why = str(e)
    if why is not None:
        res.failures.append(f"fault {name}: {why}")
        return res
    levels = band_levels(Fraction(network.level))
    multipliers = [choose_multiplier(parts, v, Fraction(network.level)) for v in levels]
    obs, constants = [], []
    for k, (level, mu) in enumerate(zip(levels, multipliers), start=1):
        constant = mu * level
        for part in parts:
            goal, v, box, region = part.at(mu)
            if not v:
                constant += Fraction(str(sp.Rational(goal)))
                continue
            obs.append(query(band_id(part.id, name, k), KIND, v, box, [Constraint(W, None, level) for W in region],
                             goal, {}, meta={"fault": name, "band": k}))
        constants.append(constant)
    with ctx.ledger.recording() as rec:
        with progress.current().activity(f"fault {name}: {len(obs)} local sups of V' along the fault-on system "
                                         f"({len(levels)} levels)"):
            sups = _sup_each(ctx, obs)
    res.entries = rec.entries
    totals = list(constants)
    for ob, e in zip(obs, sups):
        if e.answer == Answer.BOUNDED:
            totals[ob.meta["band"] - 1] += Fraction(e.bound)
        elif e.answer != Answer.EMPTY:
            res.failures.append(f"{e.id}: {e.answer}")
    res.wall_s = time.perf_counter() - t0
    if res.failures:
        return res
    res.ok, res.levels, res.sups, res.sup_total = True, levels, totals, totals[-1]
    res.multipliers = multipliers
    res.cct_bound = comparison_time(levels, totals, multipliers)
    res.compared, res.comparison, res.method = True, res.cct_bound, "comparison"
    return res


MULTIPLIER_GRID = 2048     # grid points per piece of the multiplier's estimate (steers, never a bound)


def choose_multiplier(parts: list, level: Fraction, top: Fraction) -> Fraction:
    """A multiplier mu >= 0 for level v whose bound mu v + Σ_p sup (h_p - mu s_p) the grid
    estimates put lowest (mu = 0 is the plain sum of sups). Each piece is sampled on its box shrunk
    towards the origin as the level's set is (the storages grow about quadratically)."""
    from cvnl_lang.verify.steps.network import _grid, _values
    shrink = min(1.0, 2.0 * math.sqrt(float(level) / float(top)))
    samples = []
    for part in parts:
        variables = tuple(v for v in part.order if v in (part.h.free_symbols | part.carried.free_symbols))
        if not variables:
            continue
        X = _grid(variables, {v: (part.box[v][0] * shrink, part.box[v][1] * shrink) for v in variables},
                  MULTIPLIER_GRID)
        keep = np.ones(len(X), dtype=bool)
        for W in part.within:
            if W.free_symbols <= set(variables):
                keep &= _values(W, variables, X) <= float(level)
        if keep.any():
            samples.append((_values(part.h, variables, X)[keep], _values(part.carried, variables, X)[keep]))

    def estimate(mu: float) -> float:
        return mu * float(level) + sum(float(np.max(h - mu * c)) for h, c in samples)
    plain = estimate(0.0)
    if plain <= 0 or not samples:
        return Fraction(0)
    tries = [0.0] + [plain / float(level) * 2.0 ** j for j in range(-8, 3)]
    best = min(tries, key=estimate)
    return Fraction(best).limit_denominator(1000) if best > 0 else Fraction(0)


def _size(ob) -> float:
    """max |goal| on a grid of the obligation's set (an estimate that sets the gap, never a bound)."""
    from cvnl_lang.verify.steps.network import _grid, _values
    X = _grid(ob.variables, ob.box, 4096)
    keep = np.ones(X.shape[0], dtype=bool)
    for c in ob.region:   # the piece's own set: where its storages are at most the band's level
        keep &= _values(c.expr, ob.variables, X) <= float(c.hi)
    vals = np.abs(_values(ob.goal, ob.variables, X))
    return float(np.max(vals[keep])) if keep.any() else float(np.max(vals))


def _sup_each(ctx, obs) -> list:
    """The sups, each to its own relative gap (pieces of one size decided together)."""
    tols = [SUP_TOL * max(1.0, _size(ob)) for ob in obs]
    out: list = [None] * len(obs)
    groups: dict = {}
    for k, t in enumerate(tols):   # one batch per power of two of the gap: the ledger takes one tol a call
        groups.setdefault(2.0 ** math.floor(math.log2(t)), []).append(k)
    for tol, ks in groups.items():
        for k, e in zip(ks, ctx.ledger.sup_many([obs[k] for k in ks], tol=tol)):
            out[k] = e
    return out


def comparison_time(levels: list[Fraction], sups: list[Fraction], mus: list[Fraction] | None = None) -> Fraction | None:
    """Σ_k (v_k - v_{k-1}) / m_k from v_0 = 0; None when some band is never crossed (M_k <= 0).

    On band k, V' <= mu V + C with C = M_k - mu v_k. Where mu v_{k-1} + C > 0 the band takes at
    least ∫ dV / (mu V + C) = ln(y) / mu >= 2 (y - 1) / ((y + 1) mu) (y = the rates' ratio, ln y >=
    2 (y - 1) / (y + 1) for y >= 1), which is (v_k - v_{k-1}) / m_k with m_k the rate at the band's
    midpoint; otherwise m_k = M_k, the rate at its top."""
    if any(m <= 0 for m in sups):
        return None
    mus = mus or [Fraction(0)] * len(levels)
    t, below = Fraction(0), Fraction(0)
    for v, m, mu in zip(levels, sups, mus):
        c = m - mu * v
        if mu > 0 and mu * below + c > 0:
            m = mu * (v + below) / 2 + c
        t += (v - below) / m
        below = v
    return t


def cct_bound(ctx, network, fault: dict) -> FaultBound:
    """One fault's certified CCT bound: the validated enclosure of its trajectory from the operating
    point (``fault_enclosure``; the default), the comparison bound above, or the larger of both
    (``verify { cct_bound = ... }``)."""
    from cvnl_lang.compiler.ir import SystemIR
    from .fault_enclosure import enclosure_bound, fault_on_field
    method = ctx.ir.strategy.options.get("cct_bound", "enclosure")
    t0 = time.perf_counter()
    name = fault["name"]
    if method in ("comparison", "both"):
        res = comparison_bound(ctx, network, fault)
    else:
        res = FaultBound(name, fault.get("file", ""), False)
    if method in ("enclosure", "both"):
        fault_ir = SystemIR.from_json(fault["model"])
        why = _same_states(ctx.ir, fault_ir)
        if why is not None:
            res.failures.append(f"fault {name}: {why}")
            return res
        with progress.current().activity(f"fault {name}: a validated enclosure of the fault-on trajectory"):
            enc = enclosure_bound(ctx, network, fault_ir, fault_on_field(network, ctx.ir)[1])
        res.enclosure = enc
        if enc.ok:
            if not res.ok or (res.cct_bound is not None and enc.t_bound > res.cct_bound):
                res.cct_bound, res.method = enc.t_bound, "enclosure"
            res.ok = True
        else:
            res.failures.append(f"fault {name}: {enc.failure}")
    res.wall_s = time.perf_counter() - t0
    return res


def cct_bounds(ctx, network, faults: list[dict]) -> list[FaultBound]:
    progress.current().phase(f"critical clearing times: {len(faults)} fault{'' if len(faults) == 1 else 's'}")
    return [cct_bound(ctx, network, f) for f in faults]
