"""The certified critical-clearing-time bounds of a network certificate, re-derived.

For each fault the certificate lists, the fault-on model (kept in the model's ``faults``; read
with the same rules as the model) must have the post-fault model's subsystems and states. Then,
with the network certificate's storages S_i, U_e and box D (re-derived by network.py first):
V' along the fault-on system = Σ_i ∇S_i · F_i + Σ_{a,b} (∇S_a · G^F_ab + ∇S_b · G^F_ba + ∇U_e · (F_a, F_b))
exactly when no fault-on coupling writes a state an edge storage reads (checked). Each piece's sup
minus mu_k times the storage it carries (node i: S_i; the pair of edge e: U_e; each once, so they
sum to V; mu_k >= 0 stated per level) over D ∩ {every storage it involves <= v_k} is an answer
rebuilt here; M_k = mu_k v_k + their sum bounds V' = mu_k V + Σ (pieces - mu_k s) on {x in D : V <= v_k}. From V(0) = 0 (checked), the state needs at least (v_k - v_{k-1}) / M_k to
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
        derived, lines = [], []
        if fault.get("levels") is not None:
            t_cmp = _comparison(fault, fm, net, S, edges, boxes, level, name, step)
            if t_cmp is None:
                _need(fault.get("cct_bound_s") is None, step, "a bound is stated where V never grows")
                out.append(f"{step}: V does not grow during the fault on its sets: no clearing time is needed")
                continue
            derived.append(t_cmp)
            lines.append(f"comparison {float(t_cmp):.6g} s")
        if fault.get("enclosure") is not None:
            t_enc = _enclosure(fault["enclosure"], fm, net, S, edges, boxes, level, step)
            derived.append(t_enc)
            lines.append(f"validated enclosure {float(t_enc):.6g} s")
        _need(bool(derived), step, "it states no argument for its bound (neither levels nor an enclosure)")
        t = max(derived)
        claimed = exact(fault.get("cct_bound_s"), "cct bound")
        _need(0 < claimed <= t, step, f"the stated bound {float(claimed):.6g} s exceeds the derived {float(t):.6g} s")
        out.append(f"{step}: a fault cleared before {float(claimed):.6g} s (derived {float(t):.6g} s: "
                   f"{', '.join(lines)}) leaves the state in the certified set")
    return out


def _comparison(fault, fm, net, S, edges, boxes, level, name, step) -> Fraction | None:
    """t* of the comparison argument (None: V does not grow on its sets)."""
    pieces = _pieces(fm, net, S, edges, boxes, name, step)
    levels = [exact(v, "fault level") for v in fault.get("levels") or []]
    _need(levels and all(a < b for a, b in zip([Fraction(0)] + levels, levels)) and levels[-1] <= level,
          step, "its levels must increase from 0 to at most the certificate's level")
    mus = [exact(m, "fault multiplier") for m in fault.get("multipliers") or [0] * len(levels)]
    _need(len(mus) == len(levels) and all(m >= 0 for m in mus), step,
          "one multiplier mu_k >= 0 per level")
    sups = []
    for k, (v, mu) in enumerate(zip(levels, mus), start=1):
        total = mu * v
        for id_, h, variables, domain, within in _at(pieces, mu):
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
        return None
    t, below = Fraction(0), Fraction(0)
    for v, m, mu in zip(levels, sups, mus):
        # V' <= mu V + C on the band (C = m - mu v); with mu v_{k-1} + C > 0 it takes at least
        # ∫ dV / (mu V + C) = ln(y) / mu >= 2 (y - 1) / ((y + 1) mu): the rate at the band's midpoint
        c = m - mu * v
        rate = mu * (v + below) / 2 + c if mu > 0 and mu * below + c > 0 else m
        t += (v - below) / rate
        below = v
    return t


def _enclosure(stated: dict, fm, net, S: dict, edges: list, boxes: dict, level: Fraction, step: str) -> Fraction:
    """The time up to which the validated enclosure around the stated proposal stays in R
    (verify/arb/enclosure.py), re-walked from the fault-on model, V, D and c re-derived here."""
    import numpy as np

    from cvnl_lang.verify.arb.enclosure import enclose, region_test
    from cvnl_lang.verify.bnb_format import decode_array
    h = exact(stated.get("step_s"), "enclosure step")
    _need(h > 0, step, "the enclosure's step must be positive")
    states = [x for n in net.m.names for x in net.m.subsystems[n].symbols]
    sym = {str(x): x for x in states}
    names = {x: sym[str(x)] for sub in fm.subsystems.values() for x in sub.symbols}   # same names (checked)
    F = []
    for n in net.m.names:
        total = fm.subsystems[n].f
        for (t, _), G in fm.couplings.items():
            if t == n:
                total = total + G
        F += [sp.expand(e) for e in total.subs(names, simultaneous=True)]
    _need(all(e.free_symbols <= set(states) for e in F), step, "the fault-on field reads unknown states")
    try:
        points = np.asarray(decode_array(stated.get("points")), dtype=np.float64)
        T = np.asarray(stated.get("norm"), dtype=np.float64)
    except (ValueError, TypeError, KeyError) as e:
        raise CheckFailure(step, f"the enclosure's proposal or norm cannot be read ({e})") from None
    n = len(states)
    _need(points.ndim == 2 and points.shape[1] == n and len(points) >= 1 and np.all(np.isfinite(points)), step,
          f"the enclosure's proposal is not rows of {n} finite numbers")
    _need(np.all(points[0] == 0), step, "the enclosure does not start at the operating point")
    _need(T.shape == (n, n) and np.all(np.isfinite(T)), step, f"the enclosure's norm is not a finite {n} x {n} matrix")
    V = sp.Add(*S.values(), *(U for _, _, U, _ in edges))
    box = {x: r for per in boxes.values() for x, r in per.items()}
    try:
        enc = enclose(states, F, sp.Matrix(F).jacobian(states), T.tolist(), h, points,
                      region_test(states, V, level, box))
    except (ValueError, ZeroDivisionError) as e:
        raise CheckFailure(step, f"the enclosure cannot be walked ({e})") from None
    t = enc.steps_passed * h
    claimed = exact(stated.get("bound_s"), "enclosure bound")
    _need(claimed <= t, step, f"the enclosure's stated {float(claimed):.6g} s exceeds the {float(t):.6g} s its "
          f"boxes stay in R ({enc.stop})")
    return t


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
    raw = [(f"node.{n}", sp.expand(grad_dot(S[n], n, field(n))), [S[n]], S[n]) for n in net.m.names]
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
        carried = sp.Integer(0)
        if U is not None:
            h += grad_dot(U, a, field(a)) + grad_dot(U, b, field(b))
            within.append(U)
            carried = U
        raw.append((f"pair.{a}.{b}", sp.expand(h), within, carried))
    order = [x for n in net.m.names for x in net.m.subsystems[n].symbols]
    box = {x: r for per in boxes.values() for x, r in per.items()}
    return [(id_, h, within, carried, order, box) for id_, h, within, carried in raw]


def _at(pieces: list, mu: Fraction) -> list:
    """[(id, h - mu s, variables, box, storages bounded by v_k)]: s the storage the piece carries
    (node i: S_i, the pair of edge e: U_e; each once, so they sum to V)."""
    out = []
    for id_, h, within, carried, order, box in pieces:
        goal = sp.expand(h - _rat(mu) * carried) if mu else h
        variables = tuple(x for x in order if x in goal.free_symbols)
        region = [W for W in within if W.free_symbols and W.free_symbols <= set(variables)]
        out.append((id_, goal, variables, {x: box[x] for x in variables}, region))
    return out


def _rat(q: Fraction) -> sp.Rational:
    return sp.Rational(q.numerator, q.denominator)
