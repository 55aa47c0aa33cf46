"""One decided answer (``Entry``), the content key it is stored under (``obligation_key``), and the
entries a verifier's results become.

A level is only as good as the certified answer behind it, so an entry keeps, per decided item,
its id, kind, source location, solver, answer, bound, time and leaf count: the certificate is
written from these.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np
import sympy as sp

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.verify.contract import Answer, ProofResult, SupResult


def _frac_text(x) -> str | None:
    if x is None:
        return None
    return str(Fraction(x))


def obligation_key(ob: Obligation) -> str:
    """The memo and answer-cache key of an obligation: a digest of its id, kind, variable order,
    exact box, region, goal, bound and bound networks (inputs, activation, weight shapes, dtypes
    and bytes). Every field is length-prefixed, so no two field sequences share an encoding;
    expressions enter as sympy's ``srepr`` (Rational(p, q), Floats with round-trip digits and their
    precision, Symbols with their assumptions), which tells apart expressions that print alike.
    Deterministic across processes: nothing here depends on hashing or memory addresses."""
    h = hashlib.sha256()
    put = lambda text: _put(h, text.encode())  # noqa: E731
    put(ob.id)
    put(ob.kind)
    named = list(ob.variables) + sorted((v for v in ob.box if v not in set(ob.variables)), key=sp.srepr)
    put(f"{len(ob.variables)} {len(named)}")
    for v in named:
        put(sp.srepr(v))
        lo, hi = ob.box.get(v, (None, None))
        put(_exact_text(lo))
        put(_exact_text(hi))
    put(str(len(ob.region)))
    for c in ob.region:
        put(sp.srepr(c.expr))
        put(_exact_text(c.lo))
        put(_exact_text(c.hi))
    put(sp.srepr(ob.goal))
    put(_exact_text(ob.bound))
    put(str(len(ob.functions)))
    for name, fn in sorted(ob.functions.items()):
        put(name)
        put(repr([sp.srepr(x) for x in fn.inputs]))
        put(str(fn.activation))
        put(str(len(fn.layers)))
        for W, b in fn.layers:
            _put_array(h, W)
            _put_array(h, b)
    return h.hexdigest()[:24]


def _put(h, data: bytes) -> None:
    h.update(len(data).to_bytes(8, "little"))
    h.update(data)


def _exact_text(x) -> str:
    """An exact rational as "p/q" (None as "None")."""
    if x is None:
        return "None"
    try:
        q = Fraction(x)
    except (TypeError, ValueError):
        return sp.srepr(x)
    return f"{q.numerator}/{q.denominator}"


def _put_array(h, a) -> None:
    """An array as its dtype, shape and bytes (object arrays by the repr of their values)."""
    a = np.asarray(a)
    _put(h, f"{a.dtype.str}{a.shape}".encode())
    _put(h, repr(a.tolist()).encode() if a.dtype.hasobject else np.ascontiguousarray(a).tobytes())


@dataclass
class Entry:
    id: str
    kind: str
    query: bool
    answer: Answer         # PROVED / REFUTED / UNKNOWN / BOUNDED (a query with a certified upper bound) / EMPTY
    bound: str | None      # the certified bound (plain: the bound proved; query: the certified upper bound)
    lower: str | None      # query: a certified lower bound (from a feasible point), if any
    time_s: float
    leaves: int
    origin: dict | None
    solver: str = "builtin"
    meta: dict = field(default_factory=dict)
    certificate: Any = None
    obligation: Obligation | None = None
    certificate_file: str | None = None   # the leaves live in this cache file instead of memory
    key: str | None = None                # obligation_key(obligation), set by the store that holds it

    def to_json(self, with_leaves: bool = True) -> dict:
        d = {"id": self.id, "kind": self.kind, "query": self.query, "answer": self.answer, "bound": self.bound,
             "lower": self.lower, "time_s": round(self.time_s, 4), "leaves": self.leaves, "origin": self.origin,
             "solver": self.solver, "meta": _jsonable(self.meta)}
        if with_leaves and self.certificate is not None:
            d["certificate"] = self.certificate
        elif with_leaves and self.certificate_file is not None:
            d["certificate_file"] = self.certificate_file
        return d


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, Fraction):
        return str(x)
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    return str(x)


def origin_json(ob: Obligation) -> dict | None:
    return ob.origin.to_json() if ob.origin is not None else None


def sup_entry(ob: Obligation, res: SupResult, dt: float) -> Entry:
    """The entry of a query decided in ``dt`` seconds: EMPTY, BOUNDED (a finite certified upper
    bound) or UNKNOWN."""
    if res.empty:
        answer, upper = Answer.EMPTY, None
    elif math.isnan(res.upper) or res.upper == math.inf:
        answer, upper = Answer.UNKNOWN, None
    else:
        answer, upper = Answer.BOUNDED, _frac_text(res.upper)
    return Entry(ob.id, ob.kind, True, answer, upper, _frac_text(res.lower), dt, res.leaves,
                 origin_json(ob), meta=dict(ob.meta), certificate=res.certificate, obligation=ob)


def proof_entry(ob: Obligation, res: ProofResult, dt: float) -> Entry:
    """The entry of a claim decided in ``dt`` seconds (its counterexample and reason in ``meta``)."""
    return Entry(ob.id, ob.kind, False, Answer.of_proof(res.status), _frac_text(ob.bound), None, dt,
                 res.leaves, origin_json(ob),
                 meta={**ob.meta, **({"counterexample": res.counterexample} if res.counterexample else {}),
                       **({"reason": res.reason} if res.reason else {})},
                 certificate=res.certificate, obligation=ob)
