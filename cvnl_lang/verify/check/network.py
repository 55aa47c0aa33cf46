"""The network certificate's argument, re-derived from certificate.json alone.

Claim: every trajectory that starts in R = {x in D : V(x) <= c} converges to the origin, where
V = Σ_i S_i(x_i) + Σ_e U_e(x_a, x_b), D = prod_i D_i, and the certificate states S_i, U_e, D and c.
It follows from these facts, each re-derived here (the storages are the certificate's; every
other expression is rebuilt from the model with sympy and compared exactly with the obligation
that an answer decided, whose leaves are then re-checked with arb):

  (split)  every coupling pair a <- b belongs to exactly one edge {a, b}, and each U_e reads only
           states whose equations no coupling writes; then, exactly,
           V' = Σ_i N_i + Σ_e E_e with N_i = ∇S_i · f_i and
           E_e = ∇S_a · G_ab + ∇S_b · G_ba + ∇_a U_e · f_a + ∇_b U_e · f_b;
  (node)   -S_i < 0 and N_i + Σ_{e∋i} s_{e,i} q_{e,i}² < 0 on D_i \\ {0} ((s_a, s_b) >= 0 an edge's slacks);
  (edge)   -U_e <= 0 and E_e − k_e (q_a − q_b)² <= 0 on D_a × D_b, k_e = s_a s_b / (s_a + s_b) (the
           pieces then add up to V' + Σ_e (s_a q_a + s_b q_b)² / (s_a + s_b) >= V', an identity
           checked here);
  (level)  0 < c < a lower bound of V on every face F of D_i: min_F S_i plus, for neighbours j
           whose terms are answered, min over F × D_j of U_e + S_j (each term of V is >= 0).
Each "h < 0 on the box off 0" (or "h <= 0") rests on h(0) = 0, ∇h(0) = 0 (exact) and two kinds of
answers: h <= -τ on the box outside an ellipsoid Σ (y_k / r_k)² < 1, and every Gershgorin row of
D H(y) D at most -τ on the box prod [-r_k, r_k] (so H(y) <= -τ D⁻² there, and by Taylor's formula
h(y) <= -(τ/2) Σ y_k² / d_k² in the ellipsoid). An edge piece may be stated in z = q_a - q_b when
h(q_a = z + q_b) is free of everything but z; its box must hold z's range over D_a × D_b.
Then V > c on the boundary of D, so R is closed inside D's interior and positively invariant
(V' <= 0), and V' < 0 on R \\ {0}: every trajectory from R converges to the origin.
"""
from __future__ import annotations

from fractions import Fraction

import sympy as sp

from cvnl_lang.verify.arb.serialize import SerialisationError, expr_from_json

from .answers import Answers
from .errors import CheckFailure
from .model import Model, exact


def _need(cond: bool, step: str, message: str) -> None:
    if not cond:
        raise CheckFailure(step, message)


def _rat(q: Fraction) -> sp.Rational:
    return sp.Rational(q.numerator, q.denominator)


def _vanishes(e: sp.Expr) -> bool:
    e = sp.expand(e)
    return e == 0 or sp.simplify(e) == 0


class NetworkArgument:
    def __init__(self, cert: dict, model: Model, answers: Answers):
        self.cert, self.m, self.answers = cert, model, answers
        self.data = cert.get("network_certificate")
        _need(isinstance(self.data, dict), "network", "the certificate has no network_certificate")
        self.conclusions: list[str] = []

    # ------------------------------------------------------------ what the certificate states
    def _boxes(self) -> dict:
        boxes = {}
        stated = self.data.get("boxes")
        _need(isinstance(stated, dict) and set(stated) == set(self.m.names), "network box",
              "a box must be given for every subsystem")
        for n, sub in self.m.subsystems.items():
            per = stated[n]
            _need(isinstance(per, dict) and len(per) == len(sub.symbols), "network box", f"the box of {n} is not one "
                  "range per state")
            boxes[n] = {}
            for sym in sub.symbols:
                state = str(sym).split(".", 1)[1]
                _need(state in per and isinstance(per[state], list) and len(per[state]) == 2, "network box",
                      f"no range of {sym}")
                lo, hi = exact(per[state][0], f"box of {sym}"), exact(per[state][1], f"box of {sym}")
                dlo, dhi = sub.box[sym]
                _need(lo < 0 < hi, "network box", f"the range of {sym} must contain 0 inside")
                _need(dlo <= lo and hi <= dhi, "network box", f"the range of {sym} leaves its domain")
                boxes[n][sym] = (lo, hi)
        return boxes

    def _expr(self, d, names: list[str], what: str) -> sp.Expr:
        try:
            return expr_from_json(d, variables=names, arities={})
        except (SerialisationError, TypeError, KeyError, ValueError) as e:
            raise CheckFailure("network storage", f"{what}: {e}") from None

    def _storages(self):
        stated = self.data.get("storages")
        _need(isinstance(stated, dict) and set(stated) == set(self.m.names), "network storage",
              "a storage must be given for every subsystem")
        S = {n: self._expr(stated[n], [str(s) for s in sub.symbols], f"the storage of {n}")
             for n, sub in self.m.subsystems.items()}
        edges, seen = [], set()
        for e in self.data.get("edges") or []:
            a, b = e.get("a"), e.get("b")
            _need(a in self.m.subsystems and b in self.m.subsystems and a != b, "network edge",
                  f"an edge joins two declared subsystems, not {a!r} and {b!r}")
            key = frozenset((a, b))
            _need(key not in seen, "network edge", f"the edge {a}–{b} is stated twice")
            seen.add(key)
            names = [str(s) for s in self.m.subsystems[a].symbols + self.m.subsystems[b].symbols]
            edges.append((a, b, self._expr(e.get("storage"), names, f"the storage of the edge {a}–{b}"), e))
        for (t, s), G in self.m.couplings.items():
            if any(sp.expand(g) != 0 for g in G):
                _need(frozenset((t, s)) in seen, "network split", f"the coupling {t} <- {s} belongs to no edge")
        written = {self.m.subsystems[t].symbols[k] for (t, _), G in self.m.couplings.items()
                   for k in range(G.rows) if sp.expand(G[k]) != 0}
        for a, b, U, _ in edges:
            bad = sorted(str(x) for x in U.free_symbols & written)
            _need(not bad, "network split", f"the storage of the edge {a}–{b} reads {', '.join(bad)}, which a "
                  "coupling writes (its change would involve a third subsystem)")
        return S, edges

    # ------------------------------------------------------------ the pieces
    def _grad_dot(self, V: sp.Expr, n: str, field) -> sp.Expr:
        sub = self.m.subsystems[n]
        return sum((sp.diff(V, x) * field[k] for k, x in enumerate(sub.symbols)), sp.Integer(0))

    def _zero_G(self, t: str) -> sp.Matrix:
        return sp.zeros(len(self.m.subsystems[t].symbols), 1)

    def _slack(self, a: str, b: str, e: dict):
        """(s_a, s_b, q_a, q_b): the decrease moved from the nodes a, b to the edge ((0, 0): none)."""
        stated = e.get("slack", ["0", "0"])
        _need(isinstance(stated, list) and len(stated) == 2, "network split", f"the slack of the edge {a}–{b} is "
              "not two numbers")
        s_a, s_b = (exact(x, f"slack of the edge {a}–{b}") for x in stated)
        _need(s_a >= 0 and s_b >= 0, "network split", f"the slacks of the edge {a}–{b} must be >= 0")
        if not (s_a or s_b):
            return s_a, s_b, None, None
        pos = e.get("positions")
        _need(isinstance(pos, list) and len(pos) == 2, "network split", f"the edge {a}–{b} names no positions")
        qa = next((x for x in self.m.subsystems[a].symbols if str(x) == pos[0]), None)
        qb = next((x for x in self.m.subsystems[b].symbols if str(x) == pos[1]), None)
        _need(qa is not None and qb is not None, "network split",
              f"the edge {a}–{b}'s positions are not states of {a} and {b}")
        return s_a, s_b, qa, qb

    def pieces(self, S: dict, edges: list, boxes: dict) -> list[tuple]:
        """[(id, h, strict, variables' box, edge or None)] of every local inequality. With slacks
        (s_a, s_b), node a's decrease gains s_a q_a², node b's s_b q_b² and the edge's loses
        k (q_a − q_b)², k = s_a s_b / (s_a + s_b); their sum is then V' + Σ_e (s_a q_a + s_b q_b)² /
        (s_a + s_b) >= V' (checked as an identity below)."""
        out = []
        slacks = {(a, b): self._slack(a, b, e) for a, b, _, e in edges}
        node_extra = {n: sp.Integer(0) for n in self.m.subsystems}
        for (a, b), (s_a, s_b, qa, qb) in slacks.items():
            if s_a or s_b:
                node_extra[a] += _rat(s_a) * qa ** 2
                node_extra[b] += _rat(s_b) * qb ** 2
        total, plain = sp.Integer(0), sp.Integer(0)
        for n, sub in self.m.subsystems.items():
            N = self._grad_dot(S[n], n, sub.f)
            out.append((f"network.storage.{n}", sp.expand(-S[n]), True, boxes[n], None))
            out.append((f"network.decrease.{n}", sp.expand(N + node_extra[n]), True, boxes[n], None))
            total, plain = total + N + node_extra[n], plain + N
        leftover = sp.Integer(0)
        for a, b, U, e in edges:
            E = sp.Integer(0)
            for t, s in ((a, b), (b, a)):
                E += self._grad_dot(S[t], t, self.m.couplings.get((t, s), self._zero_G(t)))
                E += self._grad_dot(U, t, self.m.subsystems[t].f)
            s_a, s_b, qa, qb = slacks[(a, b)]
            moved = sp.Integer(0)
            if s_a and s_b:
                moved = _rat(s_a * s_b / (s_a + s_b)) * (qa - qb) ** 2
            if s_a or s_b:
                leftover += (_rat(s_a) * qa + _rat(s_b) * qb) ** 2 / _rat(s_a + s_b)
            box = {**boxes[a], **boxes[b]}
            out.append((f"network.storage.{a}.{b}", sp.expand(-U), False, box, e))
            out.append((f"network.decrease.{a}.{b}", sp.expand(E - moved), False, box, e))
            total, plain = total + E - moved, plain + E
        # the pieces' sum is V' plus squares divided by positive numbers: at least V'
        _need(sp.expand(total - plain - leftover) == 0, "network split",
              "the pieces do not add up to V' plus the slacks' squares")
        return out

    def _record(self, id_: str) -> dict:
        for p in self.data.get("pieces") or []:
            if isinstance(p, dict) and p.get("id") == id_:
                return p
        raise CheckFailure("network", f"the certificate does not say how {id_} was proved")

    def check_piece(self, id_: str, h: sp.Expr, strict: bool, box: dict, tau: Fraction) -> None:
        step = id_
        if not strict and _vanishes(h):
            return   # an identically zero piece holds with equality; nothing to prove
        rec = self._record(id_)
        variables = sorted(h.free_symbols, key=str)
        domain = {v: box[v] for v in variables}
        red = rec.get("reduced")
        if red is not None:
            _need(isinstance(red, dict), step, "a malformed reduction")
            a, b = sp.Symbol(str(red.get("a")), real=True), sp.Symbol(str(red.get("b")), real=True)
            z = sp.Symbol(str(red.get("z")), real=True)
            _need(a in box and b in box and a != b and z not in box, step, "a reduction to z = a - b of two of its "
                  "states, z a new name")
            h = sp.expand(h.subs(a, z + b))
            _need(h.free_symbols <= {z}, step, f"it is not a function of {z} = {a} - {b} alone")
            variables = [z]
            domain = {z: (box[a][0] - box[b][1], box[a][1] - box[b][0])}
        order = [sp.Symbol(str(v), real=True) for v in rec.get("variables") or []]
        _need(set(order) == set(variables) and len(order) == len(variables), step,
              f"its variables {[str(v) for v in order]} are not {[str(v) for v in variables]}")
        variables = order
        at0 = {v: 0 for v in variables}
        _need(_vanishes(h.subs(at0)), step, "it does not vanish at the origin")
        _need(all(_vanishes(sp.diff(h, v).subs(at0)) for v in variables), step,
              "its gradient does not vanish at the origin")
        core = rec.get("core") or {}
        try:
            radii = {v: exact(core["radii"][str(v)], "core radius") for v in variables}
            scale = {v: exact(core["scale"][str(v)], "core scale") for v in variables}
        except (KeyError, TypeError) as e:
            raise CheckFailure(step, f"its core box is not stated ({e})") from None
        _need(all(r > 0 for r in radii.values()) and all(d > 0 for d in scale.values()), step,
              "core radii and scales must be positive")
        bound = -tau if strict else Fraction(0)
        ellipsoid = sp.Add(*[(v / _rat(radii[v])) ** 2 for v in variables])
        entry, _ = self.answers.find(step, f"{id_}.band", {"variables": variables, "domain": domain,
                                                           "projections": None, "region": [(ellipsoid, 1, None)],
                                                           "goal": h, "bound": bound})
        _need(entry.get("answer") == "PROVED", step, f"{id_}.band is {entry.get('answer')}, not PROVED")
        H = sp.hessian(h, variables)
        d = [_rat(scale[v]) for v in variables]
        inner = {v: (-radii[v], radii[v]) for v in variables}
        for k in range(len(variables)):
            row = d[k] ** 2 * H[k, k]
            for l in range(len(variables)):
                off = sp.expand(d[k] * d[l] * H[k, l])
                if l != k and off != 0:
                    row += sp.Abs(off)
            entry, _ = self.answers.find(step, f"{id_}.row{k}", {"variables": variables, "domain": inner,
                                                                 "projections": None, "region": [],
                                                                 "goal": sp.expand(row), "bound": bound})
            _need(entry.get("answer") == "PROVED", step, f"{id_}.row{k} is {entry.get('answer')}, not PROVED")

    def _face_query(self, id_: str, goal: sp.Expr, variables: list, box: dict, optional: bool):
        expected = {"variables": variables, "domain": {u: box[u] for u in variables}, "projections": None,
                    "region": [], "goal": goal, "bound": None}
        if optional:
            return self.answers.find_optional(id_, expected, "network level")
        return self.answers.find("network level", id_, expected)

    def face_minimum(self, n: str, S: dict, edges: list, boxes: dict) -> Fraction:
        """The least certified lower bound of V over the faces of D_n: on each face, S_n's minimum
        plus, for each neighbour j whose term the certificate answers, the minimum of U_e + S_j
        (every term of V is >= 0 by the pieces, so each one left out only lowers the bound)."""
        low = None
        sub = self.m.subsystems[n]
        box = boxes[n]
        nbrs = [(b if a == n else a, U) for a, b, U, _ in edges if n in (a, b)]
        for v in sub.symbols:
            for side, end in (("lo", box[v][0]), ("hi", box[v][1])):
                state = str(v).split(".", 1)[1]
                rest = [u for u in sub.symbols if u != v]
                id_ = f"network.face.{n}.{state}.{side}"
                entry, _ = self._face_query(id_, sp.expand(-S[n].subs(v, _rat(end))), rest, box, False)
                bound = self.answers.sup(entry, "network level")
                _need(bound is not None, "network level", f"{id_}: a face is never empty")
                total = -bound
                for j, U in nbrs:
                    goal = sp.expand(-(U + S[j]).subs(v, _rat(end)))
                    variables = sorted(goal.free_symbols, key=str)
                    found = self._face_query(f"{id_}.via.{j}", goal, variables, {**box, **boxes[j]}, True)
                    if found is not None:
                        via = self.answers.sup(found[0], "network level")
                        _need(via is not None, "network level", f"{id_}.via.{j}: a face is never empty")
                        total += max(Fraction(0), -via)
                low = total if low is None else min(low, total)
        return low

    # ------------------------------------------------------------ the argument
    def derive(self) -> list[str]:
        tau = exact(self.data.get("strictness"), "strictness")
        _need(tau > 0, "network", "the strictness τ must be positive")
        level = exact(self.data.get("level"), "level")
        _need(level > 0, "network level", "the level must be positive: {V <= 0} is the origin alone")
        boxes = self._boxes()
        S, edges = self._storages()
        pieces = self.pieces(S, edges, boxes)
        for id_, h, strict, box, _ in pieces:
            self.check_piece(id_, h, strict, box, tau)
        lowest = min(self.face_minimum(n, S, edges, boxes) for n in self.m.names)
        _need(level < lowest, "network level", f"the level {level} is not below the storages' certified minimum "
              f"{lowest} on their boxes' faces")
        from .fault import check_faults
        fault_lines = check_faults(self.cert, self, S, edges, boxes, level)
        self.conclusions += [
            f"network split: {len(edges)} edges cover every coupling; V' = sum of {len(self.m.names)} node and "
            f"{len(edges)} edge terms",
            f"network pieces: {len(pieces)} local inequalities re-derived and matched to their answers",
            f"network level: {float(level):.6g} < {float(lowest):.6g}, V's least certified bound on the boxes' faces",
            "region: every trajectory from {x in D : V(x) <= level} converges to the origin", *fault_lines]
        return self.conclusions


def derive_network(cert: dict, model: Model, answers: Answers) -> list[str]:
    return NetworkArgument(cert, model, answers).derive()
