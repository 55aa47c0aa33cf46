"""The certified critical-clearing-time bounds of a network certificate, re-derived.

For each fault the certificate lists, the fault-on model (kept in the model's ``faults``; read
with the same rules as the model) must have the post-fault model's subsystems and states. Then,
with the network certificate's storages S_i, U_e and box D (re-derived by network.py first):
V' along the fault-on system = Σ_i ∇S_i · F_i + Σ_{a,b} (∇S_a · G^F_ab + ∇S_b · G^F_ba + ∇U_e · (F_a, F_b))
exactly when no fault-on coupling writes a state an edge storage reads (checked). Each piece's sup
over D ∩ {every storage it involves <= v_k} is an answer rebuilt here; their sum M_k bounds V' on
{x in D : V <= v_k}. From V(0) = 0 (checked), the state needs at least (v_k - v_{k-1}) / M_k to
climb each band and cannot leave D before V reaches c, so a fault cleared before
t* = Σ_k (v_k - v_{k-1}) / M_k leaves it in R. The stated bound must not exceed t*.
"""
from __future__ import annotations

from fractions import Fraction

import sympy as sp

from .errors import CheckFailure
from .model import exact, read_model


def _need(cond: bool, step: str, message: str) -> None:
    if not cond:
        raise CheckFailure(step, message)


def check_faults(cert: dict, net, S: dict, edges: list, boxes: dict, level: Fraction) -> list[str]:
    """``net``: the NetworkArgument whose storages were re-derived; returns the conclusions."""
    stated = cert.get("faults") or []
    models = {f.get("name"): f for f in (cert["model"]["strategy"].get("options") or {}).get("faults") or []}
    out = []
    for fault in stated:
        if not fault.get("ok"):
            continue   # claims nothing
        name = fault.get("name")
        step = f"fault {name}"
        _need(name in models, step, "its fault-on model is not in the model's faults")
        fm = read_model({"model": models[name]["model"], "candidates": {}})
        _need(fm.names == net.m.names and all(
            [str(x) for x in fm.subsystems[n].symbols] == [str(x) for x in net.m.subsystems[n].symbols]
            for n in fm.names), step, "its subsystems and states are not the post-fault model's")
        _need(fault.get("x_pre") == "origin", step, "a fault is bounded from the operating point (the origin)")
        origin = {x: 0 for sub in net.m.subsystems.values() for x in sub.symbols}
        _need(all(sp.expand(V.subs(origin)) == 0 for V in [*S.values(), *(U for _, _, U, _ in edges)]), step,
              "V is not 0 at the operating point")
        pieces = _pieces(fm, net, S, edges, boxes, name, step)
        levels = [exact(v, "fault level") for v in fault.get("levels") or []]
        _need(levels and all(a < b for a, b in zip([Fraction(0)] + levels, levels)) and levels[-1] <= level,
              step, "its levels must increase from 0 to at most the certificate's level")
        sups = []
        for k, v in enumerate(levels, start=1):
            total = Fraction(0)
            for id_, h, variables, domain, within in pieces:
                if not variables:
                    total += Fraction(str(sp.Rational(h)))
                    continue
                band = f"fault.{name}.v{k}.{id_}"
                entry, _ = net.answers.find(step, band, {"variables": list(variables), "domain": domain,
                                                         "projections": None,
                                                         "region": [(W, None, v) for W in within],
                                                         "goal": h, "bound": None})
                bound = net.answers.sup(entry, step, empty=None)
                _need(bound is not None, step, f"{band}: the set is never empty")
                total += bound
            sups.append(total)
        if any(m <= 0 for m in sups):
            _need(fault.get("cct_bound_s") is None, step, "a bound is stated where V never grows")
            out.append(f"{step}: V does not grow during the fault on its sets: no clearing time is needed")
            continue
        t, below = Fraction(0), Fraction(0)
        for v, m in zip(levels, sups):
            t += (v - below) / m
            below = v
        claimed = exact(fault.get("cct_bound_s"), "cct bound")
        _need(0 < claimed <= t, step, f"the stated bound {float(claimed):.6g} s exceeds the derived {float(t):.6g} s")
        out.append(f"{step}: a fault cleared before {float(claimed):.6g} s (derived {float(t):.6g} s) leaves the "
                   "state in the certified set")
    return out


def _pieces(fm, net, S: dict, edges: list, boxes: dict, name: str, step: str) -> list:
    """[(piece id without the level, expression, variables, box, storages bounded by v_k)], in the
    pipeline's order (subsystems, then pairs in sorted order)."""
    written = {fm.subsystems[t].symbols[k] for (t, _), G in fm.couplings.items()
               for k in range(G.rows) if sp.expand(G[k]) != 0}
    for a, b, U, _ in edges:
        _need(not (U.free_symbols & written), step, f"a fault-on coupling writes a state the edge storage {a}–{b} "
              "reads")
    # the fault-on model's states are the post-fault model's symbols (same names)
    sym = {str(x): x for sub in net.m.subsystems.values() for x in sub.symbols}

    def field(n):
        return fm.subsystems[n].f.subs({x: sym[str(x)] for x in fm.subsystems[n].symbols}, simultaneous=True)

    def grad_dot(V, n, vec):
        return sum((sp.diff(V, x) * vec[k] for k, x in enumerate(net.m.subsystems[n].symbols)), sp.Integer(0))

    edge_of = {frozenset((a, b)): U for a, b, U, _ in edges}
    raw = [(f"node.{n}", sp.expand(grad_dot(S[n], n, field(n))), [S[n]]) for n in net.m.names]
    pairs = sorted({tuple(sorted(p)) for p in fm.couplings} | {tuple(sorted(p)) for p in edge_of})
    for a, b in pairs:
        h = sp.Integer(0)
        for t, s in ((a, b), (b, a)):
            if (t, s) in fm.couplings:
                G = fm.couplings[(t, s)].subs({x: sym[str(x)] for x in fm.subsystems[s].symbols + fm.subsystems[t].symbols},
                                              simultaneous=True)
                h += grad_dot(S[t], t, G)
        within = [S[a], S[b]]
        U = edge_of.get(frozenset((a, b)))
        if U is not None:
            h += grad_dot(U, a, field(a)) + grad_dot(U, b, field(b))
            within.append(U)
        raw.append((f"pair.{a}.{b}", sp.expand(h), within))
    order = [x for n in net.m.names for x in net.m.subsystems[n].symbols]
    box = {x: r for per in boxes.values() for x, r in per.items()}
    out = []
    for id_, h, within in raw:
        variables = tuple(x for x in order if x in h.free_symbols)
        region = [W for W in within if W.free_symbols and W.free_symbols <= set(variables)]
        out.append((id_, h, variables, {x: box[x] for x in variables}, region))
    return out
