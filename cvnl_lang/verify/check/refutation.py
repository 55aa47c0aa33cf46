"""A refutation, re-derived from certificate.json alone: the network's origin is unstable.

Claim: the origin of x' = F(x) (every subsystem's equations plus the couplings into it) is not
stable, so no region of attraction exists. It follows, by Lyapunov's indirect method (Khalil,
Theorem 4.7), from these facts, each re-derived here without any number the pipeline computed:

  smooth        F is C^1 near the origin: built from sums, products and powers (a negative one of
                a base nonzero at the origin, a fractional one of a positive base) and functions
                F(u) whose value and derivative (sympy's) at u(0) are finite reals, with no kink
                (a sign or abs in the derivative) there: abs(u) needs u(0) != 0, log(u) u(0) > 0,
                tan(u) cos(u(0)) != 0. By continuity each condition holds near the origin too;
  equilibrium   F(0) = 0 exactly;
  linearisation A = DF(0), rebuilt in exact rationals (sympy) from the model, equals the matrix the
                certificate states, entry by entry, in the model's state order;
  half-plane    the certificate's box [re_lo, re_hi] x [im_lo, im_hi] lies in Re > 0 (re_lo > 0);
  enclosure     an eigenvalue of A lies in that box, proved here in ball arithmetic (python-flint)
                by either
                * Gershgorin's theorem on B = V^-1 A V, V a float eigenvector matrix (exact as
                  given, its inverse enclosed by arb, so B is exactly similar to A): a union of
                  m discs disjoint from every other disc holds exactly m eigenvalues of A, and
                  a union inside the box puts an eigenvalue there; or
                * the roots of the exact characteristic polynomial det(sI - A) (fmpq), isolated
                  by arb, one of whose enclosures lies inside the box (small matrices).
Every number read is an exact rational written "p" or "p/q" (``numbers``); anything else, or a
missing field (``form``), is rejected. Each failure names its rule: "refutation <rule>: ...".
"""
from __future__ import annotations

import re
from fractions import Fraction

import numpy as np
import sympy as sp

from .errors import CheckFailure
from .model import Model

# the Gershgorin proof costs O(n^3) ball operations (seconds at a few hundred states)
MAX_STATES = 1500
# the exact characteristic polynomial's coefficients grow fast with the degree: small matrices only
CHARPOLY_MAX = 64
PRECISIONS = (53, 128)
_RATIONAL = re.compile(r"-?[0-9]{1,200}(/[0-9]{1,200})?\Z")


def _fail(rule: str, message: str) -> CheckFailure:
    return CheckFailure(f"refutation {rule}", message)


def derive_refutation(cert: dict, model: Model) -> list[str]:
    """The conclusions of a re-derived refutation; a CheckFailure naming the rule otherwise."""
    record = _record(cert)
    states, A = network_linearisation(model)
    n = len(states)
    lin = record["linearisation"]
    if lin.get("states") != states:
        raise _fail("linearisation", f"the certificate's state order {str(lin.get('states'))[:120]} is not the "
                    f"model's {states[:20]}{' …' if n > 20 else ''}")
    stated = _entries(lin.get("entries"), n)
    if stated != A:
        differ = sorted(set(stated) ^ set(A) | {k for k in set(stated) & set(A) if stated[k] != A[k]})
        i, j = differ[0]
        raise _fail("linearisation", f"the certificate's A differs from the model's Df(0) at ({states[i]}, "
                    f"{states[j]}): stated {stated.get((i, j), 0)}, the model gives {A.get((i, j), 0)} "
                    f"({len(differ)} entr{'y' if len(differ) == 1 else 'ies'} differ)")
    box = _box(record["eigenvalue"])
    (re_lo, re_hi), (im_lo, im_hi) = box
    if not re_lo > 0:
        raise _fail("half-plane", f"the box's real part starts at {re_lo} <= 0: an eigenvalue in it need not "
                    "be unstable")
    if n > MAX_STATES:
        raise _fail("enclosure", f"{n} states: more than the {MAX_STATES} this checker's proof handles")
    method = eigenvalue_in_box(A, n, box)
    if method is None:
        raise _fail("enclosure", f"no eigenvalue of A is proved inside Re λ ∈ [{re_lo}, {re_hi}], "
                    f"Im λ ∈ [{im_lo}, {im_hi}]")
    return [f"linearisation: A = Df(0) rebuilt exactly from the model ({n} states, {len(A)} nonzero entries), "
            "equal to the certificate's; the vector field is smooth near the origin and vanishes there",
            f"eigenvalue: A has an eigenvalue λ with Re λ ∈ [{float(re_lo):.10g}, {float(re_hi):.10g}] "
            f"(exactly [{re_lo}, {re_hi}]), Im λ ∈ [{float(im_lo):.10g}, {float(im_hi):.10g}] ({method}), "
            "so Re λ > 0",
            "refuted: by Lyapunov's indirect method the origin is unstable; no region of attraction exists"]


# ------------------------------------------------------------------ the certificate's statement

def _record(cert: dict) -> dict:
    linearisation = cert.get("linearisation")
    record = linearisation.get("refutation") if isinstance(linearisation, dict) else None
    if not isinstance(record, dict):
        raise _fail("form", "the certificate states no refutation to re-derive (linearisation.refutation)")
    for key, kind in (("claim", str), ("linearisation", dict), ("eigenvalue", dict)):
        if not isinstance(record.get(key), kind):
            raise _fail("form", f"the refutation's {key!r} is missing or not a {kind.__name__}")
    for part, key in (("linearisation", "method"), ("eigenvalue", "method")):
        if not isinstance(record[part].get(key), str):
            raise _fail("form", f"the refutation's {part} does not state its method")
    return record


def rational(text, what: str) -> Fraction:
    """An exact rational written "p" or "p/q" (at most 200 digits each): no decimals, exponents or nan."""
    if not isinstance(text, str) or not _RATIONAL.match(text):
        raise _fail("numbers", f"{what}: {str(text)[:60]!r} is not an exact rational written p or p/q")
    numerator, _, denominator = text.partition("/")
    if denominator and int(denominator) == 0:
        raise _fail("numbers", f"{what}: {text[:60]!r} divides by zero")
    return Fraction(int(numerator), int(denominator) if denominator else 1)


def _entries(rows, n: int) -> dict[tuple[int, int], Fraction]:
    if not isinstance(rows, list):
        raise _fail("form", "the linearisation's entries are missing")
    out: dict[tuple[int, int], Fraction] = {}
    for row in rows:
        if not (isinstance(row, list) and len(row) == 3 and all(type(v) is int for v in row[:2])):
            raise _fail("form", f"an entry of A is not [row, column, value]: {str(row)[:60]}")
        i, j = row[0], row[1]
        if not (0 <= i < n and 0 <= j < n) or (i, j) in out:
            raise _fail("form", f"the entry ({i}, {j}) of A is outside the {n}x{n} matrix or repeated")
        value = rational(row[2], f"A[{i}, {j}]")
        if value == 0:
            raise _fail("form", f"the entry ({i}, {j}) of A is listed as 0: only nonzero entries are stated")
        out[(i, j)] = value
    return out


def _box(eigenvalue: dict):
    box = []
    for part in ("real", "imag"):
        pair = eigenvalue.get(part)
        if not (isinstance(pair, list) and len(pair) == 2):
            raise _fail("form", f"the eigenvalue box's {part} part is not [lo, hi]")
        lo, hi = (rational(v, f"the box's {part} {end}") for v, end in zip(pair, ("lo", "hi")))
        if lo > hi:
            raise _fail("form", f"the box's {part} part [{lo}, {hi}] is empty")
        box.append((lo, hi))
    return tuple(box)


# ------------------------------------------------------------------ A = DF(0), from the model alone

def network_linearisation(model: Model) -> tuple[list[str], dict[tuple[int, int], Fraction]]:
    """The model's state names in order and the exact nonzero entries of DF(0)."""
    symbols = [s for n in model.names for s in model.subsystems[n].symbols]
    index = {s: k for k, s in enumerate(symbols)}
    origin = {s: sp.Integer(0) for s in symbols}
    rows: list[sp.Expr] = []
    for n in model.names:
        F = sp.Matrix(model.subsystems[n].f)
        for (target, _source), G in model.couplings.items():
            if target == n:
                F = F + G
        rows += list(F)
    A: dict[tuple[int, int], Fraction] = {}
    for i, expr in enumerate(rows):
        why = _not_smooth(expr, origin)
        if why is not None:
            raise _fail("smooth", f"the equation of {symbols[i]}: {why}; Lyapunov's indirect method needs a "
                        "vector field that is C^1 near the origin")
        if expr.xreplace(origin) != 0:
            raise _fail("equilibrium", f"the equation of {symbols[i]} does not vanish at the origin "
                        f"({expr.xreplace(origin)}): the origin is not an equilibrium")
        for s in sorted(expr.free_symbols & set(index), key=index.get):
            value = sp.diff(expr, s).xreplace(origin)
            if not isinstance(value, sp.Rational):
                raise _fail("linearisation", f"d({symbols[i]})'/d{s} at the origin is {value}, not rational")
            if value != 0:
                A[(i, index[s])] = Fraction(int(value.p), int(value.q))
    return [s.name for s in symbols], A


def _not_smooth(e: sp.Expr, origin: dict) -> str | None:
    """Why ``e`` may not be C^1 near the origin, or None (the rule ``smooth`` above)."""
    if e.is_Atom or isinstance(e, (sp.Add, sp.Mul)):
        bad = None
    elif isinstance(e, sp.Pow):
        bad = _power(e, e.args[0].xreplace(origin))
    elif isinstance(e, sp.Function) and len(e.args) == 1:
        bad = _function(e, e.args[0].xreplace(origin))
    else:
        bad = f"{type(e).__name__} is not known to be smooth"
    if bad is not None:
        return bad
    for a in e.args:
        why = _not_smooth(a, origin)
        if why is not None:
            return why
    return None


def _power(e: sp.Pow, base_at_0: sp.Expr) -> str | None:
    power = e.args[1]
    if not power.is_number:
        return f"{e} has a variable exponent"
    if power.is_integer and power >= 0:
        return None
    if power.is_integer and base_at_0.is_zero is False:
        return None
    if not power.is_integer and base_at_0.is_positive is True:
        return None
    return f"{e} is not smooth at the origin (its base is {base_at_0} there)"


def _function(e: sp.Expr, u0: sp.Expr) -> str | None:
    """F(u) is C^1 near u = u0 when F(u0) and F'(u0) are finite reals and F' has no kink at u0."""
    u = sp.Dummy("u", real=True)
    applied = e.func(u)
    derivative = sp.diff(applied, u)
    if derivative.has(sp.Heaviside, sp.DiracDelta, sp.Piecewise, sp.Min, sp.Max, sp.floor, sp.ceiling):
        return f"{e} is not smooth (its derivative is {derivative})"
    for kink in derivative.atoms(sp.sign, sp.Abs):
        if kink.args[0].xreplace({u: u0}).is_zero is not False:
            return f"{e} is not differentiable at the origin"
    for value in (applied.xreplace({u: u0}), derivative.xreplace({u: u0})):
        if value.is_finite is not True or value.is_real is not True:
            return f"{e} is not smooth at the origin ({value} there)"
    return None


# ------------------------------------------------------------------ an eigenvalue inside the box

def eigenvalue_in_box(A: dict[tuple[int, int], Fraction], n: int, box) -> str | None:
    """How an eigenvalue of the n x n matrix with these exact entries was proved inside
    ``box`` = ((re_lo, re_hi), (im_lo, im_hi)), or None when none was."""
    return _gershgorin(A, n, box) or (_characteristic_roots(A, n, box) if n <= CHARPOLY_MAX else None)


def _gershgorin(A: dict, n: int, box) -> str | None:
    """Gershgorin discs of V^-1 A V: a method text when a union of them inside the box is proved
    apart from all the other discs, else None."""
    import flint

    dense = np.zeros((n, n))
    for (i, j), v in A.items():
        dense[i, j] = float(v)
    try:
        _values, V = np.linalg.eig(dense)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(V)):
        return None
    old = flint.ctx.prec
    try:
        for prec in PRECISIONS:
            flint.ctx.prec = prec
            discs = _discs(A, n, V)
            if discs is None:
                continue
            found = _cluster_inside(discs, box)
            if found is not None:
                which = (f"{found} of the {n} discs of V^-1 A V lie inside the box and apart from the others, "
                         f"so they hold {found} eigenvalues" if found > 1 else
                         f"one of the {n} discs of V^-1 A V lies inside the box and apart from the others, "
                         "so it holds an eigenvalue")
                return f"Gershgorin: {which} of A (arb, {prec} bits)"
    finally:
        flint.ctx.prec = old
    return None


def _discs(A: dict, n: int, V: np.ndarray):
    """[(centre real, centre imag, radius)] as exact Fractions, or None when V's inverse is not proved."""
    import flint

    Ab = flint.arb_mat(n, n)
    for (i, j), v in A.items():
        Ab[i, j] = flint.arb(flint.fmpq(v.numerator, v.denominator))
    V_re, V_im = flint.arb_mat(V.real.tolist()), flint.arb_mat(V.imag.tolist())
    unit = flint.acb(0, 1)
    Vb = flint.acb_mat(V_re) + flint.acb_mat(V_im) * unit
    try:
        V_inv = Vb.inv()
    except (ZeroDivisionError, ValueError):
        return None
    B = V_inv * (flint.acb_mat(Ab * V_re) + flint.acb_mat(Ab * V_im) * unit)
    discs = []
    for i in range(n):
        off = flint.arb(0)
        for j in range(n):
            if j != i:
                off += abs(B[i, j])
        d = B[i, i]
        if not (d.is_finite() and off.is_finite()):
            return None
        re_mid, im_mid = _exact(d.real.mid()), _exact(d.imag.mid())
        radius = _upper(off) + _exact(d.real.rad()) + _exact(d.imag.rad())
        discs.append((re_mid, im_mid, radius))
    return discs


def _cluster_inside(discs: list, box) -> int | None:
    """The size of a union of discs inside the box that no other disc may touch, or None."""
    (re_lo, re_hi), (im_lo, im_hi) = box

    def inside(d):
        x, y, r = d
        return re_lo <= x - r and x + r <= re_hi and im_lo <= y - r and y + r <= im_hi

    def apart(a, b):
        (xa, ya, ra), (xb, yb, rb) = a, b
        return (xa - xb) ** 2 + (ya - yb) ** 2 > (ra + rb) ** 2

    tried: set[int] = set()
    for k, d in enumerate(discs):
        if k in tried or not (re_lo <= d[0] <= re_hi and im_lo <= d[1] <= im_hi):
            continue
        cluster, frontier = {k}, [k]
        while frontier:
            a = frontier.pop()
            for b in range(len(discs)):
                if b not in cluster and not apart(discs[a], discs[b]):
                    cluster.add(b)
                    frontier.append(b)
        tried |= cluster
        if all(inside(discs[c]) for c in cluster):
            return len(cluster)
    return None


def _characteristic_roots(A: dict, n: int, box) -> str | None:
    import flint

    M = flint.fmpq_mat(n, n)
    for (i, j), v in A.items():
        M[i, j] = flint.fmpq(v.numerator, v.denominator)
    (re_lo, re_hi), (im_lo, im_hi) = box
    for root, _multiplicity in M.charpoly().complex_roots():
        if (re_lo <= _lower(root.real) and _upper(root.real) <= re_hi
                and im_lo <= _lower(root.imag) and _upper(root.imag) <= im_hi):
            return "a root of the exact characteristic polynomial, isolated by arb"
    return None


def _exact(x) -> Fraction:
    """The exact value of an arb that is a point (a midpoint or a radius)."""
    man, exp = x.man_exp()
    return Fraction(int(man)) * Fraction(2) ** int(exp)


def _lower(x) -> Fraction:
    return _exact(x.mid()) - _exact(x.rad())


def _upper(x) -> Fraction:
    return _exact(x.mid()) + _exact(x.rad())
