"""Energy structure of a network: the storages of the network certificate, found from the model.

The paper's Step 1 compares each subsystem's decay with norm bounds of its couplings. A coupling
pair that derives from one shared potential (a lossless line's K sin(θ_j − θ_i) and its mirror, a
spring's k (x_j − x_i) both ways) has energy terms that cancel exactly, which no norm bound sees.
This pass finds that structure symbolically and builds

    V = Σ_i S_i(x_i) + Σ_e U_e(x_a, x_b)

* **pairs**: a subsystem's states split into position–velocity pairs (q, v) with q' = γ v exactly
  (γ a positive rational); couplings write velocities and read positions only;
* **edge storage** U_e = w_e Φ_e for the couplings a <- b and b <- a: Φ_e(q_a, q_b) with
  ∂Φ_e/∂q_a = −G_ab and ∂Φ_e/∂q_b = −c G_ba for a positive constant c, found by integrating
  G_ab along q_a and checked as an exact identity;
* **node storage** S_i = Σ_a κ_a (γ_a v_a²/2 + ε q_a v_a) + P_i(q): the kinetic part, the
  potential P_i of the subsystem's own weighted force at rest (−∂P_i/∂q_a = κ_a f_{v_a}(q, v = 0),
  checked exactly) and a cross term ε q v that makes the decrease strict (without it
  V' = −Σ damping ≤ 0 only);
* **weights** κ, one per position–velocity pair (a mass, up to one scale per connected part): inside
  a subsystem κ_b / κ_a = (∂f_{v_a}/∂q_b) / (∂f_{v_b}/∂q_a) makes its force at rest a gradient; along
  an edge w_e = κ_a and κ_b = c κ_a make each coupling's work on its target's kinetic part cancel
  the edge storage's change. Both are ratios on one graph, solved exactly; a cycle whose ratios
  disagree makes the structure inapplicable.

Then V' = Σ_i N_i(x_i) + Σ_e E_e(x_a, x_b) exactly, N_i = ∇S_i · f_i and
E_e = ∇S_a · G_ab + ∇S_b · G_ba + ∇U_e · (f_a, f_b) (U_e reads positions only, whose equations carry
no coupling). Soundness does not rest on any of the above: the certificate states S_i and U_e, and
its checker proves the local inequalities on N_i, E_e, S_i and U_e. The structure only makes them
true.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import sympy as sp

# a point away from every special value at which the ratio of two couplings is read off before the
# identity is checked exactly
_PROBE = (sp.Rational(3, 7), sp.Rational(-2, 5))


@dataclass(frozen=True)
class Pair:
    position: sp.Symbol
    velocity: sp.Symbol
    gamma: sp.Rational


@dataclass
class Node:
    name: str
    symbols: list
    f: sp.Matrix
    pairs: list[Pair]
    weights: list = field(default_factory=list)     # κ_a per pair
    potential: sp.Expr = sp.Integer(0)               # P_i(q): −∂P_i/∂q_a = κ_a f_{v_a}(q, v = 0)

    def storage(self, eps) -> sp.Expr:
        eps = eps if isinstance(eps, sp.Expr) else sp.Rational(eps)   # a number, or a symbol for all ε at once
        own = sum(k * (p.gamma * p.velocity ** 2 / 2 + eps * p.position * p.velocity)
                  for k, p in zip(self.weights, self.pairs))
        return sp.expand(own + self.potential)


@dataclass
class Edge:
    a: str
    b: str
    position_a: sp.Symbol
    position_b: sp.Symbol
    potential: sp.Expr           # Φ_e, with ∂Φ/∂q_a = −G_ab
    ratio: sp.Rational           # c: ∂Φ/∂q_b = −c G_ba
    weight: sp.Rational = sp.Integer(1)

    @property
    def storage(self) -> sp.Expr:
        return sp.expand(self.weight * self.potential)


@dataclass
class EnergyStructure:
    nodes: dict[str, Node]
    edges: list[Edge] = field(default_factory=list)


class NotApplicable(Exception):
    """The model has no energy structure of this kind; the message says which part is missing."""


def _constant(e: sp.Expr) -> sp.Rational | None:
    e = sp.nsimplify(e) if e.free_symbols == set() else e
    return e if isinstance(e, sp.Rational) else None


def find_pairs(name: str, symbols: list, f: sp.Matrix) -> list[Pair]:
    """The position–velocity pairs covering every state of a subsystem: q' = γ v, γ > 0."""
    pairs, used = [], set()
    for k, q in enumerate(symbols):
        rhs = sp.expand(f[k])
        for v in symbols:
            if v == q or v in used:
                continue
            gamma = _constant(sp.expand(rhs / v)) if rhs.free_symbols == {v} else None
            if gamma is not None and gamma > 0 and sp.expand(rhs - gamma * v) == 0:
                pairs.append(Pair(q, v, gamma))
                used |= {q, v}
                break
    covered = {s for p in pairs for s in (p.position, p.velocity)}
    missing = [str(s) for s in symbols if s not in covered]
    if missing:
        raise NotApplicable(f"{name}: the states {', '.join(missing)} are not position–velocity pairs "
                            "(q' = γ v with a positive constant γ)")
    return pairs


def forces_at_rest(node: Node) -> list[sp.Expr]:
    index = {s: k for k, s in enumerate(node.symbols)}
    at_rest = {p.velocity: 0 for p in node.pairs}
    return [sp.expand(node.f[index[p.velocity]].subs(at_rest)) for p in node.pairs]


def own_potential(node: Node) -> sp.Expr:
    """P(q) with −∂P/∂q_a = κ_a f_{v_a}(q, v = 0), P(0) = 0, or NotApplicable."""
    forces = [k * F for k, F in zip(node.weights, forces_at_rest(node))]
    qs = [p.position for p in node.pairs]
    t = sp.Symbol("_t", real=True)
    if len(qs) == 1:
        s = sp.Symbol("_s", real=True)
        P = -sp.integrate(forces[0].subs(qs[0], s), (s, 0, qs[0]))
    else:   # the line integral from 0 along the ray t q
        P = -sp.integrate(sum(q * F.subs({x: t * x for x in qs}, simultaneous=True) for q, F in zip(qs, forces)),
                          (t, 0, 1))
    P = sp.expand(sp.piecewise_fold(P))
    if P.has(sp.Integral, sp.Piecewise) or any(sp.expand(sp.diff(P, q) + F, trig=True) != 0
                                               for q, F in zip(qs, forces)):
        raise NotApplicable(f"{node.name}: its force at rest is not the gradient of a potential")
    return P


def _constant_ratio(num: sp.Expr, den: sp.Expr, variables) -> sp.Rational | None:
    """num / den when it is one positive rational constant (read at a probe point, then checked as
    an exact identity), else None."""
    probe = {v: _PROBE[k % 2] * (k + 1) for k, v in enumerate(sorted(variables, key=str))}
    d = sp.N(den.subs(probe), 40)
    if den == 0 or abs(d) < 1e-30:
        return None
    c = sp.nsimplify(sp.N(num.subs(probe), 40) / d, rational=True, tolerance=1e-25)
    if isinstance(c, sp.Rational) and c > 0 and sp.expand(num - c * den, trig=True) == 0:
        return c
    return None


def inner_ratios(node: Node) -> list[tuple[int, int, sp.Rational]]:
    """(a, b, κ_b / κ_a) for the pairs of a subsystem whose forces at rest depend on each other."""
    forces = forces_at_rest(node)
    qs = [p.position for p in node.pairs]
    out = []
    for a in range(len(qs)):
        for b in range(a + 1, len(qs)):
            J_ab, J_ba = sp.expand(sp.diff(forces[a], qs[b])), sp.expand(sp.diff(forces[b], qs[a]))
            if J_ab == 0 and J_ba == 0:
                continue
            r = _constant_ratio(J_ab, J_ba, qs)   # κ_a J_ab = κ_b J_ba
            if r is None:
                raise NotApplicable(f"{node.name}: the forces of {qs[a]} and {qs[b]} on each other are not one "
                                    "potential's")
            out.append((a, b, r))
    return out


def edge_potential(a: str, b: str, G_ab: sp.Expr, G_ba: sp.Expr, q_a: sp.Symbol, q_b: sp.Symbol) -> Edge:
    """Φ(q_a, q_b) with ∂Φ/∂q_a = −G_ab and ∂Φ/∂q_b = −c G_ba, c > 0, or NotApplicable."""
    s = sp.Symbol("_s", real=True)
    phi_a = -sp.integrate(G_ab.subs(q_a, s), (s, 0, q_a))
    need = sp.expand(sp.diff(phi_a, q_b), trig=True)            # = c (G_ba(0, q_b) − G_ba)
    given = sp.expand(G_ba.subs(q_a, 0) - G_ba, trig=True)
    if given == 0:
        raise NotApplicable(f"{a} <-> {b}: the coupling {b} <- {a} does not depend on {q_a}: no shared potential")
    c = _constant_ratio(need, given, [q_a, q_b])
    if c is None:
        raise NotApplicable(f"{a} <-> {b}: the couplings both ways are not one potential's forces")
    phi = sp.expand(phi_a - c * sp.integrate(G_ba.subs({q_a: 0, q_b: s}), (s, 0, q_b)))
    return Edge(a, b, q_a, q_b, phi, c)


def _coupling_row(name_t, name_s, G: sp.Matrix, t_symbols, s_symbols, pairs_t, pairs_s):
    """(written velocity of the target, read position of the target, read position of the source,
    the coupling's expression) of a coupling that writes one velocity and reads positions only."""
    rows = [k for k in range(G.rows) if sp.expand(G[k]) != 0]
    if len(rows) != 1:
        raise NotApplicable(f"{name_t} <- {name_s}: a coupling into {len(rows)} states (this form takes one "
                            "velocity per coupling)")
    written = t_symbols[rows[0]]
    pair = next((p for p in pairs_t if p.velocity == written), None)
    if pair is None:
        raise NotApplicable(f"{name_t} <- {name_s}: it writes {written}, which is not a velocity")
    expr = sp.expand(G[rows[0]])
    read_s = sorted((expr.free_symbols & set(s_symbols)), key=str)
    read_t = sorted((expr.free_symbols & set(t_symbols)), key=str)
    positions_s = {p.position for p in pairs_s}
    if len(read_s) != 1 or read_s[0] not in positions_s or (read_t and read_t != [pair.position]):
        raise NotApplicable(f"{name_t} <- {name_s}: it must read one position of the source and at most the "
                            f"position of {written}")
    return written, pair.position, read_s[0], expr


def detect(der) -> EnergyStructure:
    """The energy structure of a derivation (``compiler.passes.derive``), or NotApplicable."""
    nodes = {}
    for name, sd in der.subsystems.items():
        nodes[name] = Node(name, list(sd.symbols), sd.f, find_pairs(name, list(sd.symbols), sd.f))
    rows = {}
    for (t, s), cd in der.couplings.items():
        nt, ns = nodes[t], nodes[s]
        rows[(t, s)] = _coupling_row(t, s, cd.G, nt.symbols, ns.symbols, nt.pairs, ns.pairs)
    edges = []
    for (t, s) in sorted(rows):
        if (s, t) not in rows:
            raise NotApplicable(f"{t} <- {s} has no mirror coupling {s} <- {t}: no shared potential (a one-way "
                                "coupling)")
        if t > s:
            continue
        _, q_t, q_s, g_ts = rows[(t, s)]
        _, q_s2, q_t2, g_st = rows[(s, t)]
        if q_s2 != q_s or q_t2 != q_t:
            raise NotApplicable(f"{t} <-> {s}: the two couplings read other positions")
        edges.append(edge_potential(t, s, g_ts, g_st, q_t, q_s))
    _weights(nodes, edges)
    for node in nodes.values():
        node.potential = own_potential(node)
    return EnergyStructure(nodes, edges)


def _pair_of(node: Node, position) -> int:
    return next(k for k, p in enumerate(node.pairs) if p.position == position)


def _weights(nodes: dict[str, Node], edges: list[Edge]) -> None:
    """κ on the graph of pairs: ratios inside subsystems (inner_ratios) and along edges (κ_b = c κ_a),
    solved from one root per connected part and checked on every ratio exactly; then scaled so that
    the largest κ is 1 (the storages keep the model's own size)."""
    ratios = []      # ((subsystem, pair), (subsystem, pair), κ_second / κ_first)
    for n, node in nodes.items():
        ratios += [((n, a), (n, b), r) for a, b, r in inner_ratios(node)]
    for e in edges:
        ratios.append(((e.a, _pair_of(nodes[e.a], e.position_a)), (e.b, _pair_of(nodes[e.b], e.position_b)),
                       e.ratio))
    neighbours: dict = {(n, k): [] for n, node in nodes.items() for k in range(len(node.pairs))}
    for u, v, r in ratios:
        neighbours[u].append((v, r))
        neighbours[v].append((u, 1 / r))
    weight: dict = {}
    for root in neighbours:
        if root in weight:
            continue
        weight[root] = sp.Integer(1)
        todo = [root]
        while todo:
            u = todo.pop()
            for v, r in neighbours[u]:
                if v not in weight:
                    weight[v] = weight[u] * r
                    todo.append(v)
    for u, v, r in ratios:
        if weight[v] != r * weight[u]:
            raise NotApplicable(f"the potentials' weights disagree around a cycle through {u[0]} and {v[0]}")
    top = max(weight.values())
    for n, node in nodes.items():
        node.weights = [weight[(n, k)] / top for k in range(len(node.pairs))]
    for e in edges:
        e.weight = weight[(e.a, _pair_of(nodes[e.a], e.position_a))] / top


def as_fraction(x) -> Fraction:
    x = sp.Rational(x)
    return Fraction(int(x.p), int(x.q))


# ---------------------------------------------------------------- the decrease, split by node and edge
def node_decrease(node: Node, eps) -> sp.Expr:
    S = node.storage(eps)
    return sp.expand(sum(sp.diff(S, x) * node.f[k] for k, x in enumerate(node.symbols)))


def edge_decrease(structure: EnergyStructure, edge: Edge, couplings: dict, eps) -> sp.Expr:
    """E_e = ∇S_a · G_ab + ∇S_b · G_ba + ∇U_e · (f_a, f_b)."""
    total = sp.Integer(0)
    U = edge.storage
    for t, s in ((edge.a, edge.b), (edge.b, edge.a)):
        nt = structure.nodes[t]
        S = nt.storage(eps)
        G = couplings[(t, s)].G
        total += sum(sp.diff(S, x) * G[k] for k, x in enumerate(nt.symbols))
        total += sum(sp.diff(U, x) * nt.f[k] for k, x in enumerate(nt.symbols))
    return sp.expand(total)


def reduced(expr: sp.Expr, q_a: sp.Symbol, q_b: sp.Symbol, z: sp.Symbol) -> sp.Expr | None:
    """``expr`` as a function of z = q_a − q_b alone (None when it is not one)."""
    g = sp.expand(expr.subs(q_a, z + q_b))
    return g if q_b not in g.free_symbols and g.free_symbols <= {z} else None
