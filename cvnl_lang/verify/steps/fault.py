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
    sups: list = field(default_factory=list)       # M(v_1) .. M(v_K)
    entries: list = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    wall_s: float = 0.0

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
        out.append((f"fault.{name}.node.{n}", h, [S[n]]))
    pairs = sorted({tuple(sorted(p)) for p in couplings} | {tuple(sorted(p)) for p in edges})
    for a, b in pairs:
        h = sp.Integer(0)
        for t, s in ((a, b), (b, a)):
            if (t, s) in couplings:
                h += grad_dot(S[t], t, couplings[(t, s)])
        e = edges.get(frozenset((a, b)))
        within = [S[a], S[b]]
        if e is not None:
            h += grad_dot(e.storage, a, fields[a]) + grad_dot(e.storage, b, fields[b])
            within.append(e.storage)
        out.append((f"fault.{name}.pair.{a}.{b}", sp.expand(h), within))
    box = {v: r for per in att.boxes.values() for v, r in per.items()}
    order = [v for n in st.nodes for v in symbols[n]]
    result = []
    for id_, h, within in out:
        variables = tuple(v for v in order if v in h.free_symbols)
        # a storage bounds the piece's variables only when it reads no other variable
        region = [W for W in within if W.free_symbols and W.free_symbols <= set(variables)]
        result.append((id_, h, variables, {v: box[v] for v in variables}, region))
    return result


def cct_bound(ctx, network, fault: dict) -> FaultBound:
    """The certified CCT bound of one fault (``fault``: an entry of the model's ``faults``)."""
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
    constant = sum((Fraction(str(sp.Rational(h))) for _, h, v, _, _ in parts if not v), Fraction(0))
    levels = band_levels(Fraction(network.level))
    obs = [query(band_id(id_, name, k), KIND, v, box,
                 [Constraint(W, None, level) for W in region], h, {}, meta={"fault": name, "band": k})
           for k, level in enumerate(levels, start=1) for id_, h, v, box, region in parts if v]
    with ctx.ledger.recording() as rec:
        with progress.current().activity(f"fault {name}: {len(obs)} local sups of V' along the fault-on system "
                                         f"({len(levels)} levels)"):
            sups = _sup_each(ctx, obs)
    res.entries = rec.entries
    totals = [constant] * len(levels)
    for ob, e in zip(obs, sups):
        if e.answer == Answer.BOUNDED:
            totals[ob.meta["band"] - 1] += Fraction(e.bound)
        elif e.answer != Answer.EMPTY:
            res.failures.append(f"{e.id}: {e.answer}")
    res.wall_s = time.perf_counter() - t0
    if res.failures:
        return res
    res.ok, res.levels, res.sups, res.sup_total = True, levels, totals, totals[-1]
    res.cct_bound = comparison_time(levels, totals)
    return res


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


def comparison_time(levels: list[Fraction], sups: list[Fraction]) -> Fraction | None:
    """Σ_k (v_k - v_{k-1}) / M_k from v_0 = 0; None when some band is never crossed (M_k <= 0)."""
    if any(m <= 0 for m in sups):
        return None
    t, below = Fraction(0), Fraction(0)
    for v, m in zip(levels, sups):
        t += (v - below) / m
        below = v
    return t


def cct_bounds(ctx, network, faults: list[dict]) -> list[FaultBound]:
    progress.current().phase(f"critical clearing times: {len(faults)} faults")
    return [cct_bound(ctx, network, f) for f in faults]
