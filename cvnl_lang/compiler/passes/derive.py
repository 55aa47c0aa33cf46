"""derive: linearisation, exact Lyapunov matrices and Jacobians of every subsystem and coupling.

For each subsystem i:  A_i = Df_i(0) (exact, sympy), P_i solving A_i^T P_i + P_i A_i = -Q_i *exactly* as a
linear system over the rationals, g_i = f_i - A_i x_i and Dg_i. For each coupling pair (i <- j): G_ij (the sum of
all coupling terms i <- j, one row per state of i) and DG_ij, its Jacobian with respect to (x_i, x_j).

Soundness notes
- Hurwitz test without floating point: for Q > 0, the Lyapunov equation has a unique solution P > 0 iff A is
  Hurwitz. We solve it exactly and check P > 0 by Sylvester's criterion on exact leading minors.
- Eigenvalue bounds used by later passes (lambda_min(P), lambda_max(P), lambda_min(Q)) come with rigorous rational
  enclosures from real-root isolation of the exact characteristic polynomial (sympy's ``Poly.intervals``, which is
  exact arithmetic), so a pipeline can use a sound lower bound of lambda_min and upper bound of lambda_max.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import sympy as sp

from cvnl_lang.compiler.ir import SystemIR
from cvnl_lang.compiler.symbolic import subsystem_field, subsystem_symbols, to_sympy
from cvnl_lang.diagnostics import Diagnostic, DiagnosticBag, Instance, ModelError, merge_instances

# numpy is imported where it is used: `cvnlc check` runs only linearise / hurwitz_lyapunov_matrix, and on a
# Hurwitz model those need sympy alone, which keeps `check` a fraction of a second faster.
DERIVATION_VERSION = 1
# Width of the rational eigenvalue enclosures (they are exact brackets; this only controls tightness).
ENCLOSURE_WIDTH = sp.Rational(1, 10**15)

# Diagnostic codes of this pass (E2xx: dynamics/domains, E3xx: Lyapunov specs).
E_NOT_HURWITZ = "E250"
E_NOT_EQUILIBRIUM = "E251"
E_IRRATIONAL_LINEARISATION = "E252"
E_BAD_Q = "E350"


@dataclass
class Enclosure:
    """A rigorous rational bracket lo <= value <= hi of a real number."""

    lo: Fraction
    hi: Fraction

    def to_json(self) -> dict:
        return {"lo": str(self.lo), "hi": str(self.hi)}


@dataclass
class SubsystemDerivation:
    name: str
    symbols: list[sp.Symbol]
    f: sp.Matrix
    A: sp.Matrix            # exact Rational
    Q: sp.Matrix            # exact Rational, symmetric positive definite
    P: sp.Matrix            # exact Rational: A^T P + P A = -Q holds exactly
    P_float: np.ndarray     # scipy.linalg.solve_continuous_lyapunov, for comparison and numeric work
    residual_exact: float   # max |A^T P + P A + Q| for the exact P (0 by construction; recorded as a check)
    residual_float: float   # the same for P_float in float64
    lam_min_P: float
    lam_max_P: float
    lam_min_Q: float
    lam_min_P_enclosure: Enclosure
    lam_max_P_enclosure: Enclosure
    lam_min_Q_enclosure: Enclosure
    g: sp.Matrix            # f - A x
    Dg: sp.Matrix           # Jacobian of g
    choice: str = "Q from the model"   # how P was chosen (the model's Q, or network_p.py)

    @property
    def V(self) -> sp.Expr:
        """The quadratic form x^T P x (exact)."""
        x = sp.Matrix(self.symbols)
        return sp.expand((x.T * self.P * x)[0, 0])

    def to_json(self) -> dict:
        return {"states": [str(s) for s in self.symbols], "f": _mat_text(self.f), "A": _mat_text(self.A),
                "Q": _mat_text(self.Q), "P": _mat_text(self.P), "P_float": [[repr(float(v)) for v in row]
                                                                         for row in self.P_float],
                "residual_exact": repr(self.residual_exact), "residual_float": repr(self.residual_float),
                "lam_min_P": self.lam_min_P_enclosure.to_json(), "lam_max_P": self.lam_max_P_enclosure.to_json(),
                "lam_min_Q": self.lam_min_Q_enclosure.to_json(), "g": _mat_text(self.g), "Dg": _mat_text(self.Dg)}


@dataclass
class CouplingDerivation:
    target: str
    source: str
    G: sp.Matrix    # n_target rows: the sum of all coupling terms target <- source
    DG: sp.Matrix   # Jacobian of G with respect to (x_target, x_source)
    variables: list[sp.Symbol] = field(default_factory=list)  # x_target then x_source

    def to_json(self) -> dict:
        return {"target": self.target, "source": self.source, "variables": [str(s) for s in self.variables],
                "G": _mat_text(self.G), "DG": _mat_text(self.DG)}


@dataclass
class Derivation:
    network: str
    subsystems: dict[str, SubsystemDerivation]
    couplings: dict[tuple[str, str], CouplingDerivation]

    def to_json(self) -> dict:
        return {"derivation_version": DERIVATION_VERSION, "network": self.network,
                "subsystems": {k: v.to_json() for k, v in self.subsystems.items()},
                "couplings": [c.to_json() for _, c in sorted(self.couplings.items())]}

    def dumps(self) -> str:
        import json
        return json.dumps(self.to_json(), indent=2, sort_keys=True) + "\n"


def _mat_text(m: sp.Matrix) -> list[list[str]]:
    """Exact text of a matrix (sympy's str prints Rationals as p/q; deterministic for a fixed sympy)."""
    return [[sp.sstr(m[i, j], order="lex") for j in range(m.cols)] for i in range(m.rows)]


# ---------------------------------------------------------------- exact linear algebra
def solve_lyapunov_exact(A: sp.Matrix, Q: sp.Matrix) -> sp.Matrix | None:
    """The unique symmetric P with A^T P + P A = -Q, in exact rationals; None if the system is singular."""
    from sympy.polys.domains import QQ
    from sympy.polys.matrices import DomainMatrix

    n = A.rows
    idx = {}
    for i in range(n):
        for j in range(i, n):
            idx[(i, j)] = len(idx)

    def unknown(i, j):
        return idx[(min(i, j), max(i, j))]

    rows, rhs = [], []
    for i in range(n):
        for j in range(i, n):
            # (A^T P + P A)_{ij} = sum_k A_ki P_kj + P_ik A_kj
            row = [QQ(0)] * len(idx)
            for k in range(n):
                row[unknown(k, j)] += QQ(A[k, i].p, A[k, i].q)
                row[unknown(i, k)] += QQ(A[k, j].p, A[k, j].q)
            rows.append(row)
            rhs.append([QQ(-Q[i, j].p, Q[i, j].q)])
    M = DomainMatrix(rows, (len(idx), len(idx)), QQ)
    if M.det() == 0:
        return None
    sol = M.lu_solve(DomainMatrix(rhs, (len(idx), 1), QQ)).to_Matrix()
    return sp.Matrix(n, n, lambda i, j: sp.Rational(sol[unknown(i, j), 0]))


def is_positive_definite_exact(M: sp.Matrix) -> bool:
    """Sylvester's criterion on exact leading principal minors (M symmetric, rational)."""
    if M != M.T:
        return False
    return all(M[:k, :k].det() > 0 for k in range(1, M.rows + 1))


def eigen_enclosures(M: sp.Matrix) -> tuple[Enclosure, Enclosure]:
    """Rigorous rational brackets of lambda_min and lambda_max of a symmetric rational matrix.

    All roots of the characteristic polynomial are real (M symmetric); ``Poly.intervals`` isolates them with exact
    rational endpoints, refined to ENCLOSURE_WIDTH."""
    t = sp.Symbol("t")
    poly = sp.Poly(M.charpoly(t).as_expr(), t, domain="QQ")
    ivs = poly.intervals(eps=ENCLOSURE_WIDTH)
    if not ivs:
        raise ValueError("characteristic polynomial without real roots: matrix not symmetric?")
    (lo0, hi0), _ = ivs[0]
    (lo1, hi1), _ = ivs[-1]
    f = lambda r: Fraction(int(sp.Rational(r).p), int(sp.Rational(r).q))  # noqa: E731
    return Enclosure(f(lo0), f(hi0)), Enclosure(f(lo1), f(hi1))


def _is_rational_matrix(M: sp.Matrix) -> bool:
    return all(isinstance(v, sp.Rational) for v in M)


AUTO_Q = "network"   # no Q in the model: P_i chosen for the network (network_p.py)


def _q_matrix(ir: SystemIR, name: str, n: int, bag: DiagnosticBag) -> sp.Matrix | str | None:
    ly = ir.lyapunov_for(name, "quadratic")
    spec = AUTO_Q if ly is None else ly.settings.get("Q", AUTO_Q)
    if spec == AUTO_Q:
        return AUTO_Q
    span = ly.span if ly is not None else ir.subsystem(name).span
    if spec == "identity":
        return sp.eye(n)
    try:
        rows = [[sp.Rational(Fraction(str(v)).numerator, Fraction(str(v)).denominator) for v in row] for row in spec]
        Q = sp.Matrix(rows)
    except (TypeError, ValueError, ZeroDivisionError):
        bag.error(E_BAD_Q, f"Q for subsystem {name} must be 'identity' or a matrix of exact numbers", span)
        return None
    if Q.shape != (n, n) or not is_positive_definite_exact(Q):
        bag.error(E_BAD_Q, f"Q for subsystem {name} must be a symmetric positive definite {n}x{n} matrix", span,
                  hint="use Q = identity")
        return None
    return Q


# ---------------------------------------------------------------- the pass
@dataclass
class Linearisation:
    symbols: list[sp.Symbol]
    f: sp.Matrix
    A: sp.Matrix            # exact Rational: Df(0)


def _simplified(v: sp.Expr) -> sp.Expr:
    """sp.simplify, skipped for an exact Rational (the common case), which it would return unchanged."""
    return v if isinstance(v, sp.Rational) else sp.simplify(v)


def linearise(ir: SystemIR, name: str, bag: DiagnosticBag) -> Linearisation | None:
    """f_i and its exact rational linearisation A_i = Df_i(0); E251 / E252 (reported to ``bag``) and None
    when the origin is no equilibrium or A_i is not rational."""
    sub = ir.subsystem(name)
    x = subsystem_symbols(sub)
    f = subsystem_field(sub)
    at_zero = {s: 0 for s in x}
    f0 = f.subs(at_zero)
    if any(_simplified(v) != 0 for v in f0):
        bag.error(E_NOT_EQUILIBRIUM, f"the origin is not an equilibrium of subsystem {name}: f(0) = {list(f0)}",
                  sub.span, hint="shift the states so that the equilibrium is at 0", instance=Instance(name))
        return None
    J = f.jacobian(x)
    A = J.subs(at_zero).applyfunc(_simplified)
    if not _is_rational_matrix(A):
        bag.error(E_IRRATIONAL_LINEARISATION,
                  f"the linearisation of subsystem {name} at 0 has non-rational entries {A.tolist()}", sub.span,
                  notes=("exact Lyapunov matrices need a rational A_i = Df_i(0)",), instance=Instance(name))
        return None
    return Linearisation(x, f, A)


def hurwitz_lyapunov_matrix(ir: SystemIR, name: str, A: sp.Matrix, Q: sp.Matrix, bag: DiagnosticBag
                            ) -> sp.Matrix | None:
    """The exact P > 0 with A^T P + P A = -Q, or E250 (reported to ``bag``) and None: for Q > 0 such a P
    exists iff A is Hurwitz. An eigenvalue on the imaginary axis makes the equation singular or P not
    positive definite, so a linearisation that is stable but not exponentially stable is rejected too:
    the method needs exponential stability of every isolated subsystem."""
    P = solve_lyapunov_exact(A, Q)
    if P is not None and is_positive_definite_exact(P):
        return P
    import numpy as np

    eigenvalues = np.linalg.eigvals(np.array(A.tolist(), dtype=float))
    notes = [f"eigenvalues of A (float): {', '.join(f'{v:.6g}' for v in eigenvalues)}"]
    scale = max(1.0, float(np.max(np.abs(eigenvalues))))
    rightmost = float(np.max(eigenvalues.real))
    if abs(rightmost) <= 1e-9 * scale:
        notes.append("the rightmost eigenvalue lies on the imaginary axis (to float precision): the origin may be "
                     "stable, but the linearisation cannot show the exponential stability the method needs")
    bag.error(E_NOT_HURWITZ, f"the linearisation A = Df(0) of subsystem {name} is not Hurwitz",
              ir.subsystem(name).span, notes=tuple(notes),
              hint="the method needs an exponentially stable origin for every isolated subsystem",
              instance=Instance(name))
    return None


def stability_diagnostics(ir: SystemIR) -> list[Diagnostic]:
    """What the derivation rejects in the isolated subsystems (E250 not Hurwitz, E251, E252), without its
    Q, P or coupling work: for `cvnlc check`. Whether A is Hurwitz does not depend on Q (any Q > 0 has a
    P > 0 iff A is Hurwitz), so Q = I decides it exactly as `derive` does with the model's Q."""
    bag = DiagnosticBag()
    for sub in ir.subsystems:
        lin = linearise(ir, sub.name, bag)
        if lin is not None:
            hurwitz_lyapunov_matrix(ir, sub.name, lin.A, sp.eye(len(lin.symbols)), bag)
    return merge_instances(bag.items)


def derive_subsystem(ir: SystemIR, name: str, bag: DiagnosticBag, fraction: float | None = None
                     ) -> SubsystemDerivation | None:
    """``fraction``: for a subsystem whose model gives no Q, the shift of network_p.py (None: 0)."""
    import numpy as np
    from scipy.linalg import solve_continuous_lyapunov

    lin = linearise(ir, name, bag)
    if lin is None:
        return None
    x, f, A = lin.symbols, lin.f, lin.A
    Q = _q_matrix(ir, name, len(x), bag)
    if Q is None:
        return None
    A_float = np.array(A.tolist(), dtype=float)
    choice = "Q from the model"
    if isinstance(Q, str):
        from cvnl_lang.compiler.passes.network_p import shift_for
        alpha = shift_for(A, fraction or 0.0) if np.all(np.linalg.eigvals(A_float).real < 0) else Fraction(0)
        shifted = A + sp.Rational(alpha.numerator, alpha.denominator) * sp.eye(len(x))
        P = solve_lyapunov_exact(shifted, sp.eye(len(x)))
        if P is not None and alpha > 0:
            Q = sp.eye(len(x)) + 2 * sp.Rational(alpha.numerator, alpha.denominator) * P
            choice = (f"chosen for the network: (A + alpha I)'P + P(A + alpha I) = -I with alpha = {alpha} "
                      f"({fraction:g} of -max Re eig(A)), so Q = I + 2 alpha P")
        else:
            Q, choice = sp.eye(len(x)), "Q = identity (no Q in the model)"
    P = hurwitz_lyapunov_matrix(ir, name, A, Q, bag)
    if P is None:
        return None
    Q_float = np.array(Q.tolist(), dtype=float)
    # scipy solves a X + X a^H = q, so pass a = A^T, q = -Q.
    P_float = solve_continuous_lyapunov(A_float.T, -Q_float)
    res_exact_m = A.T * P + P * A + Q
    residual_exact = float(max(abs(v) for v in res_exact_m))
    residual_float = float(np.max(np.abs(A_float.T @ P_float + P_float @ A_float + Q_float)))
    lmin_P, lmax_P = eigen_enclosures(P)
    lmin_Q, _ = eigen_enclosures(Q)
    P_num = np.array(P.tolist(), dtype=float)
    ev_P = np.linalg.eigvalsh(P_num)
    g = (f - A * sp.Matrix(x)).applyfunc(sp.expand)
    Dg = g.jacobian(x)
    return SubsystemDerivation(
        name=name, symbols=x, f=f, A=A, Q=Q, P=P, P_float=P_float, residual_exact=residual_exact,
        residual_float=residual_float, lam_min_P=float(ev_P[0]), lam_max_P=float(ev_P[-1]),
        lam_min_Q=float(np.linalg.eigvalsh(Q_float)[0]), lam_min_P_enclosure=lmin_P, lam_max_P_enclosure=lmax_P,
        lam_min_Q_enclosure=lmin_Q, g=g, Dg=Dg, choice=choice)


def derive_coupling(ir: SystemIR, target: str, source: str) -> CouplingDerivation:
    tsub, ssub = ir.subsystem(target), ir.subsystem(source)
    xt, xs = subsystem_symbols(tsub), subsystem_symbols(ssub)
    rows = []
    for state in tsub.state_names:
        terms = [to_sympy(c.expr) for c in ir.couplings
                 if c.target == target and c.source == source and c.state == state]
        rows.append(sp.Add(*terms))
    G = sp.Matrix(rows)
    return CouplingDerivation(target, source, G, G.jacobian(xt + xs), xt + xs)


def derive(ir: SystemIR) -> "Derivation":
    """Derive every subsystem and coupling; raises ModelError (all diagnostics together) if any subsystem fails."""
    bag = DiagnosticBag()
    pairs = []
    for c in ir.couplings:
        if (c.target, c.source) not in pairs:
            pairs.append((c.target, c.source))
    cps = {p: derive_coupling(ir, *p) for p in pairs}
    fraction = _network_fraction(ir, cps)
    subs: dict[str, SubsystemDerivation] = {}
    for s in ir.subsystems:
        d = derive_subsystem(ir, s.name, bag, fraction)
        if d is not None:
            subs[s.name] = d
    if bag.has_errors:
        raise ModelError(merge_instances(bag.items))   # a template used in a loop: one diagnostic
    return Derivation(ir.network, subs, cps)


def _network_fraction(ir: SystemIR, cps: dict) -> float | None:
    """network_p.py's shift for the subsystems without a Q (None when every subsystem has one)."""
    import numpy as np

    auto = [s.name for s in ir.subsystems if _q_matrix(ir, s.name, len(s.states), DiagnosticBag()) == AUTO_Q]
    if not auto:
        return None
    from cvnl_lang.compiler.passes.network_p import choose_fraction
    A, sizes = {}, {}
    for s in ir.subsystems:
        x = subsystem_symbols(s)
        A[s.name] = subsystem_field(s).jacobian(x).subs({v: 0 for v in x})
        sizes[s.name] = len(x)
        if not _is_rational_matrix(A[s.name]) or not np.all(
                np.linalg.eigvals(np.array(A[s.name].tolist(), dtype=float)).real < 0):
            return None   # derive_subsystem reports it
    DG0 = {p: np.array(cd.DG.subs({v: 0 for v in cd.variables}).tolist(), dtype=float) for p, cd in cps.items()}
    try:
        return choose_fraction(A, DG0, sizes)[0]
    except (TypeError, ValueError):
        return None
