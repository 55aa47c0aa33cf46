"""certificate.json's ``network_certificate``: what the network form claims, for its checker
(``verify/check/network.py``) to re-derive: the storages, the boxes, the cross-term weight, each
local inequality's core box and the level."""
from __future__ import annotations

from fractions import Fraction


def _f(q) -> str:
    return str(Fraction(q))


def network_json(result) -> dict:
    from cvnl_lang.verify.arb.serialize import expr_to_json
    att, st = result.attempt, result.structure
    return {
        "claim": "every trajectory from {x in D : V(x) <= level} converges to the origin, "
                 "V = sum of the subsystem storages S_i and the edge storages U_e",
        "strictness": _f(result.strictness), "epsilon_cross": _f(att.eps), "box_scale": _f(att.scale), "level": _f(result.level),
        "level_float": float(result.level),
        "boxes": {n: {str(v).split(".", 1)[1]: [_f(lo), _f(hi)] for v, (lo, hi) in box.items()}
                  for n, box in att.boxes.items()},
        "storages": {n: expr_to_json(att.faces[n]) for n in st.nodes},
        "weights": {n: {str(p.velocity): str(k) for p, k in zip(node.pairs, node.weights)} for n, node in st.nodes.items()},
        "edges": [{"a": e.a, "b": e.b, "storage": expr_to_json(e.storage), "weight": str(e.weight),
                   "positions": [str(e.position_a), str(e.position_b)],
                   "slack": [_f(x) for x in att.slack.get((e.a, e.b), (0, 0))]} for e in st.edges],
        "pieces": [{"id": p.id, **{k: v for k, v in p.meta.items()}, "strict": p.strict, "zero": p.zero,
                    "variables": [str(v) for v in p.variables], "reduced": p.reduced,
                    "core": None if p.core is None else {
                        "radii": {str(v): _f(r) for v, r in p.core["radii"].items()},
                        "scale": {str(v): _f(r) for v, r in p.core["scale"].items()}}}
                   for p in att.pieces],
        "face_minima": {n: _f(v) for n, v in result.face_minima.items()},
        "face_bounds": [{"subsystem": fb.node, "face": f"{fb.state}.{fb.side}", "own": _f(fb.own),
                         "via": {j: _f(v) for j, v in fb.via.items()}, "total": _f(fb.total)}
                        for fb in result.face_bounds],
        "wall_s": round(result.wall_s, 3),
    }


def faults_json(bounds) -> list[dict]:
    """certificate.json's ``faults``: per fault-on model, the certified CCT bound and the argument
    that gave it: ``enclosure`` (the proposal's points, step and norm, which the checker validates
    again) and/or the comparison bound t* = Σ_k (v_k - v_{k-1}) / m_k (its levels v_k, multipliers
    and sums M_k of its pieces' sups, the answers ``fault.<name>.v<k>.*``); the fault starts at the
    origin (the operating point)."""
    from cvnl_lang.verify.bnb_format import encode_array
    out = []
    for fb in bounds:
        d = {"name": fb.name, "file": fb.file, "ok": fb.ok, "x_pre": "origin",
             "pieces": [e.id for e in fb.entries]}
        if fb.ok:
            d["method"] = fb.method
            if fb.compared:
                d["sup_total"] = _f(fb.sup_total)
                d["levels"] = [_f(v) for v in fb.levels]
                d["sups"] = [_f(m) for m in fb.sups]
                d["multipliers"] = [_f(m) for m in fb.multipliers]
                d["comparison_bound_s"] = None if fb.comparison is None else _f(fb.comparison)
            enc = fb.enclosure
            if enc is not None and enc.ok:
                d["enclosure"] = {"step_s": _f(enc.h), "norm": enc.T, "points": encode_array(enc.points),
                                  "bound_s": _f(enc.t_bound), "stop": enc.stop, "error_max": enc.error_max,
                                  "wall_s": round(enc.wall_s, 3)}
            d["cct_bound_s"] = None if fb.cct_bound is None else _f(fb.cct_bound)
            d["cct_bound_s_float"] = None if fb.cct_bound is None else float(fb.cct_bound)
        else:
            d["failures"] = fb.failures
        out.append(d)
    return out
