"""The network certificate: V = Σ_i S_i + Σ_e U_e from the model's energy structure, each of its
local inequalities proved in one subsystem's or one edge's own variables.

Claim (checked by ``verify/check/network.py``): with D = prod_i D_i a box inside the domains and
slacks (s_a, s_b) >= 0 per edge (0 unless an edge needs one), k_e = s_a s_b / (s_a + s_b),
  (node)  S_i > 0 and N_i + Σ_{e∋i} s_{e,i} q_{e,i}² < 0 on D_i \\ {0}, N_i = ∇S_i · f_i;
  (edge)  U_e >= 0 and E_e − k_e z_e² <= 0 on D_a × D_b (z_e = q_a − q_b; in z where they depend
          on it alone);
  (level) V > c on every face of D (network_level.py), c > 0;
V' = Σ N_i + Σ E_e is the sum of those pieces minus Σ_e (s_a q_a + s_b q_b)² / (s_a + s_b) <= 0, so the set
R = {x in D : V(x) <= c} is positively invariant (V' <= 0, V > c on the boundary of D) and V' < 0 on
R \\ {0}: every trajectory from R converges to the origin. A slack lets a node whose decrease has
room pay for an edge whose share of V' turns positive far out (a line's force past its peak).

This module picks ε (the cross term) and D with numeric estimates (never a proof), asks the
ledger for every proof and face query (``compiler/passes/network_queries.py``) and reads the
level off the faces' certified bounds.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import sympy as sp

from cvnl_lang import progress
from cvnl_lang.compiler.passes import energy
from cvnl_lang.compiler.passes import network_queries as NQ
from cvnl_lang.verify.contract import Answer

from . import network_level as level_of

TAU = Fraction(1, 2 ** 40)        # strictness of the node inequalities (S_i >= τ, N_i <= -τ off the core)
LEVEL_SHRINK = Fraction(1, 2 ** 20)   # c sits this fraction below the faces' certified minimum
BOX_SCALES = (Fraction(1), Fraction(9, 10), Fraction(4, 5), Fraction(7, 10), Fraction(13, 20), Fraction(3, 5), Fraction(1, 2),
              Fraction(2, 5), Fraction(1, 4))
EPS_FRACTIONS = (Fraction(1, 4), Fraction(1, 8), Fraction(1, 2), Fraction(1, 16))
CORE_FRACTION = Fraction(1, 4)     # the core box's half-width: this share of the box's nearer end
GRID_POINTS = 4096                 # numeric probes per check (estimates that steer, never a proof)


@dataclass
class Piece:
    """One local inequality "h <= 0" (h = -S_i, N_i, -U_e or E_e) in its own variables."""
    id: str
    variables: tuple
    box: dict
    h: sp.Expr
    strict: bool
    meta: dict
    reduced: dict | None = None     # {"z": name, "a": position, "b": position} when h is in z = a − b
    core: dict | None = None        # {"radii", "scale"} of its core box, once chosen

    @property
    def zero(self) -> bool:
        return self.h == 0


@dataclass
class NetworkAttempt:
    eps: Fraction
    scale: Fraction
    boxes: dict                     # subsystem -> {symbol: (lo, hi)}
    pieces: list[Piece] = field(default_factory=list)
    faces: dict = field(default_factory=dict)   # subsystem -> storage S_i
    estimate_failure: str | None = None
    slack: dict = field(default_factory=dict)   # (a, b) -> (s_a, s_b): decrease moved from the nodes to the edge


def _frac(x) -> Fraction:
    return energy.as_fraction(x)


def _rational(q: Fraction) -> sp.Rational:
    return sp.Rational(q.numerator, q.denominator)


def _domain_boxes(ir, structure, scale: Fraction) -> dict:
    out = {}
    for n, node in structure.nodes.items():
        sub = ir.subsystem(n)
        out[n] = {sym: (Fraction(st.lo) * scale, Fraction(st.hi) * scale) for sym, st in zip(node.symbols, sub.states)}
    return out


def _z_symbol(a: str, b: str) -> sp.Symbol:
    return sp.Symbol(f"z_{a}_{b}", real=True)


EPS = sp.Symbol("_eps", real=True)   # the cross-term weight, kept symbolic until chosen


@dataclass
class Terms:
    """Every storage and decrease term with ε symbolic (each is affine in ε): derived once, then
    evaluated at each ε the plan tries."""
    node_storage: dict
    node_decrease: dict
    edge_storage: dict
    edge_decrease: dict


def derive_terms(structure, couplings) -> Terms:
    nodes = structure.nodes
    return Terms({n: node.storage(EPS) for n, node in nodes.items()},
                 {n: energy.node_decrease(node, EPS) for n, node in nodes.items()},
                 {(e.a, e.b): e.storage for e in structure.edges},
                 {(e.a, e.b): energy.edge_decrease(structure, e, couplings, EPS) for e in structure.edges})


def _at(expr, eps: Fraction) -> sp.Expr:
    return sp.expand(expr.subs(EPS, _rational(eps)))


def _position_of(e, n: str) -> sp.Symbol:
    return e.position_a if n == e.a else e.position_b


def build_pieces(structure, terms: Terms, eps: Fraction, boxes: dict, slack: dict | None = None) -> list[Piece]:
    """The local inequalities at ε on ``boxes``. ``slack`` {(a, b): (s_a, s_b)}, both >= 0, moves
    decrease from the nodes to an edge: node a's decrease gets + s_a q_a², node b's + s_b q_b², the
    edge's − k z² with k = s_a s_b / (s_a + s_b); since s_a q_a² + s_b q_b² − k (q_a − q_b)² =
    (s_a q_a + s_b q_b)² / (s_a + s_b) >= 0, the pieces' sum is at least V'."""
    slack = slack or {}
    pieces = []
    for n, node in structure.nodes.items():
        extra = sp.Add(*[_rational(slack[(e.a, e.b)][0 if n == e.a else 1]) * _position_of(e, n) ** 2
                         for e in structure.edges if (e.a, e.b) in slack and n in (e.a, e.b)])
        for what, h in (("storage", -_at(terms.node_storage[n], eps)),
                        ("decrease", sp.expand(_at(terms.node_decrease[n], eps) + extra))):
            var = tuple(v for v in node.symbols if v in h.free_symbols)
            pieces.append(Piece(f"network.{what}.{n}", var, {v: boxes[n][v] for v in var}, h, True,
                                {"subsystem": n, "what": what}))
    for e in structure.edges:
        z = _z_symbol(e.a, e.b)
        lo_a, hi_a = boxes[e.a][e.position_a]
        lo_b, hi_b = boxes[e.b][e.position_b]
        zbox = {z: (lo_a - hi_b, hi_a - lo_b)}
        full_vars = tuple(structure.nodes[e.a].symbols) + tuple(structure.nodes[e.b].symbols)
        full_box = {**boxes[e.a], **boxes[e.b]}
        moved = _rational(edge_share(*slack.get((e.a, e.b), (0, 0)))) * (e.position_a - e.position_b) ** 2
        for what, h in (("storage", -terms.edge_storage[(e.a, e.b)]),
                        ("decrease", sp.expand(_at(terms.edge_decrease[(e.a, e.b)], eps) - moved))):
            meta = {"edge": [e.a, e.b], "what": what}
            g = energy.reduced(h, e.position_a, e.position_b, z)
            if g is not None:
                pieces.append(Piece(f"network.{what}.{e.a}.{e.b}", (z,), zbox, g, False, meta,
                                    {"z": z.name, "a": str(e.position_a), "b": str(e.position_b)}))
            else:
                used = tuple(v for v in full_vars if v in h.free_symbols)
                pieces.append(Piece(f"network.{what}.{e.a}.{e.b}", used, {v: full_box[v] for v in used}, h, False,
                                    meta))
    return pieces


# ---------------------------------------------------------------- numeric estimates (steer only)
def _grid(variables, box, count=GRID_POINTS) -> np.ndarray:
    d = len(variables)
    per = max(3, int(round(count ** (1.0 / d))) | 1)   # odd: the centre line is sampled
    axes = [np.linspace(float(box[v][0]), float(box[v][1]), per) for v in variables]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def _values(expr, variables, X) -> np.ndarray:
    fn = sp.lambdify(list(variables), expr, modules="numpy")
    out = fn(*[X[:, k] for k in range(X.shape[1])])
    return np.broadcast_to(np.asarray(out, dtype=float), (X.shape[0],))


def estimated_violation(piece: Piece) -> str | None:
    """Where the piece's inequality fails on a grid of its box (None: nowhere on the grid)."""
    if piece.zero:
        return None
    X = _grid(piece.variables, piece.box)
    vals = _values(piece.h, piece.variables, X)
    norm = np.sum(X ** 2, axis=1)
    bad = (vals > 0) & (norm > 1e-18)
    if piece.strict:
        bad |= (vals >= 0) & (norm > 1e-18)
    if not bad.any():
        return None
    k = int(np.argmax(np.where(bad, vals, -np.inf)))
    where = ", ".join(f"{v} = {X[k, j]:.3g}" for j, v in enumerate(piece.variables))
    return f"{piece.id}: {piece.h if len(str(piece.h)) < 80 else 'the expression'} = {vals[k]:.3g} > 0 at {where}"


def _hessian_at_zero(h, variables) -> np.ndarray:
    H = sp.hessian(h, variables).subs({v: 0 for v in variables})
    return np.array(H.tolist(), dtype=float)


def core_scaling(piece: Piece) -> dict:
    """D = diag(1/sqrt|H_kk(0)|), rational: the Gershgorin rows of D H D then compare the off-diagonal
    terms with 1."""
    H0 = _hessian_at_zero(piece.h, piece.variables)
    out = {}
    for k, v in enumerate(piece.variables):
        hk = abs(H0[k, k])
        out[v] = Fraction(1) if hk < 1e-300 else Fraction(1 / math.sqrt(hk)).limit_denominator(10 ** 6)
    return out


def core_radii(piece: Piece, scale: dict, rows: list) -> dict | None:
    """The core box's half-widths: the largest of a few shrinking tries on which every scaled
    Gershgorin row (``rows``) is negative on a grid (None when none is)."""
    reach = {v: min(-piece.box[v][0], piece.box[v][1]) for v in piece.variables}
    share = CORE_FRACTION
    for _ in range(6):
        radii = {v: Fraction(reach[v] * share).limit_denominator(10 ** 6) for v in piece.variables}
        inner = {v: (-radii[v], radii[v]) for v in piece.variables}
        X = _grid(piece.variables, inner, 1024)
        if all(np.all(_values(r, piece.variables, X) < 0) for r in rows):
            return radii
        share /= 2
    return None


def choose_eps(structure, terms: Terms) -> Fraction | None:
    """ε_max: the largest cross-term weight at which every node's storage has a positive definite
    and its decrease a negative definite Hessian at the origin (bisection on a numeric test; the
    Hessians at 0 are affine in ε, so each is derived once)."""
    mats = []
    for n, node in structure.nodes.items():
        for expr, sign in ((terms.node_storage[n], 1.0), (terms.node_decrease[n], -1.0)):
            H = sp.hessian(expr, node.symbols).subs({v: 0 for v in node.symbols})
            H0 = np.array(H.subs(EPS, 0).tolist(), dtype=float)
            H1 = np.array(H.subs(EPS, 1).tolist(), dtype=float) - H0
            mats.append((sign * H0, sign * H1))

    def ok(eps: float) -> bool:
        return all(np.linalg.eigvalsh(A + eps * B)[0] > 0 for A, B in mats)
    hi = 4.0
    if ok(hi):
        return Fraction(4)
    probe = 1e-3
    if not ok(probe):
        return None
    lo = probe
    for _ in range(20):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return Fraction(lo).limit_denominator(10 ** 4)


SLACK_MARGIN = Fraction(5, 4)    # the slack asked for: this multiple of what the edge's grid needs


def edge_share(s_a, s_b) -> Fraction:
    """k = s_a s_b / (s_a + s_b): the most of (q_a − q_b)² that s_a q_a² + s_b q_b² covers."""
    s_a, s_b = Fraction(s_a), Fraction(s_b)
    return s_a * s_b / (s_a + s_b) if s_a and s_b else Fraction(0)


def _room(piece: Piece, position) -> float:
    """How much of q² a node's decrease can take on its grid: min (−N_i) / q² where q ≠ 0."""
    X = _grid(piece.variables, piece.box)
    k = piece.variables.index(position)
    q = X[:, k]
    keep = np.abs(q) > 1e-9
    return float(np.min(-_values(piece.h, piece.variables, X)[keep] / q[keep] ** 2))


def edge_slack(structure, pieces: list, failures: list) -> dict | None:
    """{(a, b): (s_a, s_b)} for edge decreases in z that fail on their grids: each edge needs
    k_e = the grid's largest E_e(z) / z² times the margin, and its two nodes share it within the room
    their decreases have (``_room``, ``_share``); None when anything else fails (a node piece, an
    edge piece not in z alone) or the nodes have no room: slack cannot mend those."""
    need = {}
    for piece, _ in failures:
        if piece.meta.get("what") != "decrease" or "edge" not in piece.meta or piece.reduced is None:
            return None
        X = _grid(piece.variables, piece.box)
        zz = X[:, 0]
        keep = np.abs(zz) > 1e-12
        k = float(np.max(_values(piece.h, piece.variables, X)[keep] / zz[keep] ** 2))
        if not (k > 0 and math.isfinite(k)):
            return None
        need[tuple(piece.meta["edge"])] = k * float(SLACK_MARGIN)
    if not need:
        return None
    node_piece = {p.meta["subsystem"]: p for p in pieces if p.meta.get("what") == "decrease" and "subsystem" in p.meta}
    edges = {(e.a, e.b): e for e in structure.edges}
    room = {}
    for (a, b) in need:
        for n, q in ((a, edges[(a, b)].position_a), (b, edges[(a, b)].position_b)):
            if n not in room:
                room[n] = _room(node_piece[n], q) if q in node_piece[n].variables else 0.0
    if any(not (room[n] > 0) for n in room):
        return None
    return _share(need, room)


ROOM_USE = 0.9        # the share of a node's room its edges' slacks may take (the grid misses some)
PRICE_ROUNDS = 60


def _share(need: dict, room: dict) -> dict | None:
    """Split each edge's k_e into s_a = k (1 + r), s_b = k (1 + 1 / r) (which covers exactly k) so
    that no node pays more than ROOM_USE of its room: prices p_n, r = sqrt(p_b / p_a) minimises
    p_a s_a + p_b s_b per edge, and an overloaded node's price rises until none is (None: no split
    found)."""
    price = {n: 1.0 / room[n] for n in room}
    for _ in range(PRICE_ROUNDS):
        split = {}
        paid = {n: 0.0 for n in room}
        for (a, b), k in need.items():
            r = math.sqrt(price[b] / price[a])
            split[(a, b)] = (k * (1 + r), k * (1 + 1 / r))
            paid[a] += split[(a, b)][0]
            paid[b] += split[(a, b)][1]
        load = {n: paid[n] / (ROOM_USE * room[n]) for n in room}
        if max(load.values()) <= 1:
            return {e: tuple(Fraction(x).limit_denominator(10 ** 6) + Fraction(1, 10 ** 6) for x in sa_sb)
                    for e, sa_sb in split.items()}
        for n in room:
            price[n] *= max(load[n], 0.5) ** 2
    return None


def face_estimate(S, variables, box) -> float:
    best = math.inf
    for v in variables:
        for end in box[v]:
            rest = [u for u in variables if u != v]
            if not rest:
                best = min(best, float(S.subs(v, _rational(end))))
                continue
            X = _grid(rest, box, 1024)
            best = min(best, float(np.min(_values(S.subs(v, _rational(end)), rest, X))))
    return best


def plan(ctx, structure) -> tuple[NetworkAttempt | None, list[str]]:
    """The (ε, box) to prove: the largest box scale, then the ε fraction, whose pieces hold on the
    grids; the failures seen on the way (for the diagnostic)."""
    terms = derive_terms(structure, ctx.der.couplings)
    eps_max = choose_eps(structure, terms)
    seen = []
    if eps_max is None:
        return None, ["no cross-term weight ε makes every node's storage and decrease definite at the origin "
                      "(a subsystem without damping?)"]
    for scale in BOX_SCALES:
        boxes = _domain_boxes(ctx.ir, structure, scale)
        for frac in EPS_FRACTIONS:
            eps = Fraction(eps_max * frac).limit_denominator(10 ** 4)
            pieces = build_pieces(structure, terms, eps, boxes)
            failures = [(p, f) for p in pieces for f in [estimated_violation(p)] if f]
            slack = edge_slack(structure, pieces, failures)
            if slack:     # only edge decreases failed: let their nodes' decrease pay for them
                pieces = build_pieces(structure, terms, eps, boxes, slack)
                failures = [(p, f) for p in pieces for f in [estimated_violation(p)] if f]
            if not failures:
                att = NetworkAttempt(eps, scale, boxes, pieces)
                att.faces = {n: _at(terms.node_storage[n], eps) for n in structure.nodes}
                att.slack = slack or {}
                return att, seen
            seen.append(f"box scale {scale}, ε = {eps}: {failures[0][1]}")
    return None, seen


# ---------------------------------------------------------------- proofs
def obligations_of(piece: Piece):
    if piece.zero:
        return []
    scale = core_scaling(piece)
    rows = NQ.gershgorin_rows(piece.h, piece.variables, scale)
    radii = core_radii(piece, scale, rows)
    if radii is None:
        return None
    piece.core = {"radii": radii, "scale": scale}
    return NQ.tight(piece.id, piece.variables, piece.box, piece.h, radii, scale, TAU if piece.strict else Fraction(0),
                    piece.meta, rows=rows)


@dataclass
class NetworkResult:
    ok: bool
    level: Fraction | None
    attempt: NetworkAttempt | None
    structure: object
    entries: list = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    face_minima: dict = field(default_factory=dict)
    face_bounds: list = field(default_factory=list)   # network_level.FaceBound per face
    strictness: Fraction = TAU


def prove_attempt(ctx, structure, att: NetworkAttempt) -> NetworkResult:
    obs, failures = [], []
    for piece in att.pieces:
        got = obligations_of(piece)
        if got is None:
            failures.append(f"{piece.id}: no core box around the origin on which its Hessian is definite")
        else:
            obs += got
    res = NetworkResult(False, None, att, structure, failures=failures)
    if failures:
        return res
    n_faces = sum(2 * len(structure.nodes[n].symbols) for n in att.faces)
    with ctx.ledger.recording() as rec:
        with progress.current().activity(f"network certificate: {len(obs)} local proofs, {n_faces} face "
                                         "queries and their neighbours' terms"):
            proofs = ctx.ledger.prove_many(obs)
            res.failures = [f"{e.id}: {e.answer}" for e in proofs if e.answer != Answer.PROVED]
            bounds = level_of.certified_level(ctx.ledger, structure, att.faces, att.boxes, res.failures)
    res.entries = rec.entries
    if res.failures or bounds is None:
        return res
    res.face_bounds = bounds
    minima = {}
    for fb in bounds:
        minima[fb.node] = min(minima.get(fb.node, fb.total), fb.total)
    res.face_minima = minima
    low = min(minima.values())
    if low <= 0:
        res.failures.append(f"the storages' smallest value on their boxes' faces is {float(low):.3g}, not positive")
        return res
    res.level = low - low * LEVEL_SHRINK
    res.ok = True
    return res


def network_step(ctx) -> NetworkResult:
    """Detect the structure, plan, prove; a result whose failures say what held it back."""
    t0 = time.perf_counter()
    try:
        structure = energy.detect(ctx.der)
    except energy.NotApplicable as e:
        return NetworkResult(False, None, None, None, failures=[f"no energy structure: {e}"],
                             wall_s=time.perf_counter() - t0)
    progress.current().line(f"network certificate: {len(structure.nodes)} subsystem storages, "
                            f"{len(structure.edges)} edge storages")
    att, seen = plan(ctx, structure)
    if att is None:
        return NetworkResult(False, None, None, structure, failures=seen[-3:] or ["no box passes the estimates"],
                             wall_s=time.perf_counter() - t0)
    res = prove_attempt(ctx, structure, att)
    res.wall_s = time.perf_counter() - t0
    return res
