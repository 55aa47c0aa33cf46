"""The ledger: every query and obligation the pipeline decides, memoised by content.

A level is only as good as the certified answer behind it, so the ledger keeps, per decided
item, its id, kind, source location, solver, answer, bound, time and leaf count — the
certificate is written from it. Memoisation is keyed by (id, a digest of the obligation's
levels/bounds), so a level search that revisits a level reuses the earlier answer.
"""
from __future__ import annotations

import hashlib
import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np
import sympy as sp

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.fsutil import atomic_write_text
from cvnl_lang.verify.answers.twins import TwinRegistry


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
    answer: str            # PROVED / REFUTED / UNKNOWN / BOUNDED (a query with a certified upper bound) / EMPTY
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

    def to_json(self, with_leaves: bool = True) -> dict:
        d = {"id": self.id, "kind": self.kind, "query": self.query, "answer": self.answer, "bound": self.bound,
             "lower": self.lower, "time_s": round(self.time_s, 4), "leaves": self.leaves, "origin": self.origin,
             "solver": self.solver, "meta": _jsonable(self.meta)}
        if with_leaves and self.certificate is not None:
            d["certificate"] = self.certificate
        elif with_leaves and self.certificate_file is not None:
            d["certificate_file"] = self.certificate_file
        return d


def _leaf_count(res) -> int:
    cert = getattr(res, "certificate", None)
    if isinstance(cert, dict) and "leaves" in cert:
        from cvnl_lang.verify.bnb_format import leaf_count
        return leaf_count(cert)
    return int(getattr(res, "leaves", 0) or getattr(res, "boxes_processed", 0) or 0)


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


class Ledger:
    """Decides queries/obligations through a verifier and remembers every answer."""

    def __init__(self, verifier, tol: float = 1e-4, cache_dir=None, on_event=None, twins: bool = True):
        # cache_dir: a content-addressed store of answers (one JSON file per obligation digest), so a
        # killed run resumes and an edited model recomputes only the obligations whose content changed.
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.on_event = on_event or (lambda *a: None)
        self.cached = 0
        self.verifier = verifier
        self.tol = tol
        self.entries: list[Entry] = []
        self._memo: dict[str, Entry] = {}
        self.hits = 0
        self.decided: list[Entry] = []  # answers the verifier computed in this run (not memo or cache)
        # per thread: the open recorders, and (inside map_threads) the entries decided so far
        self._local = threading.local()
        # answers shared by obligations equal up to names (identical subsystems; see twins.py)
        self.twins = TwinRegistry(enabled=twins)

    @property
    def _recorders(self) -> list[list[Entry]]:
        stack = getattr(self._local, "recorders", None)
        if stack is None:
            stack = self._local.recorders = []
        return stack

    def _append(self, e: Entry) -> None:
        pending = getattr(self._local, "pending", None)
        (pending if pending is not None else self.entries).append(e)

    def map_threads(self, fn, items) -> list:
        """[fn(x) for x in items], run in threads when the verifier can decide queries in parallel
        (each thread's queries go to its worker pool or cluster). Results, recorded entries and the
        ledger's entry list come out in the order of ``items``, as a sequential run gives them."""
        items = list(items)
        n = int(getattr(self.verifier, "parallel", 1) or 1)
        if n <= 1 or len(items) <= 1:
            return [fn(x) for x in items]
        start = getattr(self.verifier, "start", None)
        if start is not None:
            start()
        outer = list(self._recorders)

        def run(x):
            own: list[Entry] = []
            self._local.recorders, self._local.pending = [own], []
            try:
                return fn(x), own, self._local.pending
            finally:
                self._local.recorders, self._local.pending = [], None

        with ThreadPoolExecutor(max_workers=min(n, len(items))) as pool:
            done = list(pool.map(run, items))
        out = []
        for value, used, new in done:
            for r in outer:
                r.extend(used)
            self.entries.extend(new)
            out.append(value)
        return out

    def recording(self):
        """Context manager collecting every entry used inside it (memo hits included), so a step
        can say exactly which answers its levels rest on."""
        ledger = self

        class _Rec:
            def __enter__(self):
                self.entries = []
                ledger._recorders.append(self.entries)
                return self

            def __exit__(self, *exc):
                # by identity: list.remove compares by equality, and an enclosing recorder holding
                # the same entries so far (a thread's first recording) would be closed instead
                stack = ledger._recorders
                del stack[next(i for i, r in enumerate(stack) if r is self.entries)]
                return False
        return _Rec()

    def _load(self, key: str, ob: Obligation) -> Entry | None:
        if self.cache_dir is None:
            return None
        path = self.cache_dir / f"{key}.json"
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        if d.get("solver") != getattr(self.verifier, "name", "builtin"):
            return None
        e = Entry(d["id"], d["kind"], d["query"], d["answer"], d["bound"], d["lower"], d["time_s"], d["leaves"],
                  d["origin"], d.get("solver", "builtin"), d.get("meta", {}), None, ob,
                  certificate_file=f"cache/{key}.json" if d.get("certificate") is not None else None)
        self.cached += 1
        self._memo[key] = e
        self._append(e)
        return e

    def _store(self, key: str, e: Entry) -> None:
        if self.cache_dir is None or e.answer == "UNKNOWN":  # unknowns are retried on the next run
            return
        atomic_write_text(self.cache_dir / f"{key}.json", json.dumps(e.to_json(with_leaves=True)))
        if e.certificate is not None:  # memory stays bounded: the leaves are on disk from now on
            e.certificate, e.certificate_file = None, f"cache/{key}.json"

    def _touch(self, e: Entry) -> Entry:
        for r in self._recorders:
            r.append(e)
        return e

    def _origin(self, ob: Obligation):
        return ob.origin.to_json() if ob.origin is not None else None

    def _known(self, ob: Obligation) -> tuple[str, Entry | None]:
        """(digest, the answer already decided in this run, stored in the cache or decided for a
        twin, or None)."""
        key = obligation_key(ob)
        if key in self._memo:
            self.hits += 1
            return key, self._touch(self._memo[key])
        hit = self._load(key, ob)
        if hit is None:
            hit = self._from_twin(key, ob)
        return key, (self._touch(hit) if hit is not None else None)

    @property
    def twinned(self) -> int:
        return self.twins.renamed

    def _from_twin(self, key: str, ob: Obligation) -> Entry | None:
        """An entry for ``ob`` renamed from its decided twin's (None if there is none)."""
        found = self.twins.twin_of(key, ob, self.cache_dir)
        if found is None:
            return None
        twin, cert = found
        e = Entry(ob.id, ob.kind, twin.query, twin.answer, twin.bound, twin.lower, 0.0, twin.leaves,
                  self._origin(ob), twin.solver, {**ob.meta, "twin_of": twin.id}, cert, ob)
        self._memo[key] = e
        self._append(e)
        self._store(key, e)
        return e

    def sup(self, ob: Obligation, tol: float | None = None) -> Entry:
        """Certified upper bound of sup goal over the region (answer BOUNDED or EMPTY)."""
        key, known = self._known(ob)
        if known is not None:
            return known
        self.on_event("running", ob)
        release = self.twins.claim(key, ob)
        try:
            t0 = time.perf_counter()
            res = self.verifier.sup(ob, tol if tol is not None else self.tol)
            return self._touch(self._record_sup(key, ob, res, time.perf_counter() - t0))
        finally:
            release()

    def _record_sup(self, key: str, ob: Obligation, res, dt: float) -> Entry:
        if getattr(res, "empty", False):
            answer, upper = "EMPTY", None
        elif res.upper is None or res.upper != res.upper or res.upper == float("inf"):
            answer, upper = "UNKNOWN", None
        else:
            answer, upper = "BOUNDED", _frac_text(res.upper)
        lower = res.lower if res.lower not in (None, float("-inf")) else None
        e = Entry(ob.id, ob.kind, True, answer, upper, _frac_text(lower), dt, _leaf_count(res),
                  self._origin(ob), meta=dict(ob.meta), certificate=getattr(res, "certificate", None), obligation=ob)
        self.decided.append(e)
        self._memo[key] = e
        self._append(e)
        self.twins.register(key, e)
        self._store(key, e)
        self.on_event(e.answer, ob)
        return e

    def _todo(self, keys: list[str], obs: list[Obligation]) -> list[int]:
        """Indices of a batch the verifier must decide: not memoised, cached or twinned, and only
        the first of twins within the batch (the others are renamed from it afterwards)."""
        todo, seen = [], set()
        for i, (k, ob) in enumerate(zip(keys, obs)):
            if k in self._memo or self._load(k, ob) is not None or self._from_twin(k, ob) is not None:
                continue
            digest = self.twins.digest(k, ob)
            if digest is not None and digest in seen:
                continue
            seen.add(digest)
            todo.append(i)
        return todo

    def sup_many(self, obs: list[Obligation], tol: float | None = None) -> list[Entry]:
        """``sup`` of independent queries; the verifier may decide the unanswered ones in parallel
        (``verifier.sup_many``: a process pool, or a Dask cluster)."""
        tol = tol if tol is not None else self.tol
        keys = [obligation_key(ob) for ob in obs]
        todo = self._todo(keys, obs)
        many = getattr(self.verifier, "sup_many", None)
        if many is not None and len(todo) > 1:
            for i in todo:
                self.on_event("running", obs[i])
            t0 = time.perf_counter()
            results = many([obs[i] for i in todo], tol)
            dt = (time.perf_counter() - t0) / len(todo)
            for i, res in zip(todo, results):
                self._record_sup(keys[i], obs[i], res, dt)
        out = []
        for k, ob in zip(keys, obs):
            if k in self._memo:
                out.append(self._touch(self._memo[k]))
            else:
                out.append(self.sup(ob, tol))
        return out

    def prove_many(self, obs: list[Obligation], **limits) -> list[Entry]:
        """``prove`` of independent obligations, in parallel where the verifier can."""
        keys = [obligation_key(ob) for ob in obs]
        todo = self._todo(keys, obs)
        many = getattr(self.verifier, "prove_many", None)
        if many is not None and len(todo) > 1:
            t0 = time.perf_counter()
            results = many([obs[i] for i in todo], **limits)
            dt = (time.perf_counter() - t0) / len(todo)
            for i, res in zip(todo, results):
                self._record_proof(keys[i], obs[i], res, dt)
        return [self._touch(self._memo[k]) if k in self._memo else self.prove(ob, **limits) for k, ob in zip(keys, obs)]

    def prove(self, ob: Obligation, **limits) -> Entry:
        key, known = self._known(ob)
        if known is not None:
            return known
        self.on_event("running", ob)
        release = self.twins.claim(key, ob)
        try:
            t0 = time.perf_counter()
            res = self.verifier.prove(ob, **limits)
            return self._touch(self._record_proof(key, ob, res, time.perf_counter() - t0))
        finally:
            release()

    def _record_proof(self, key: str, ob: Obligation, res, dt: float) -> Entry:
        e = Entry(ob.id, ob.kind, False, res.status, _frac_text(ob.bound), None, dt,
                  _leaf_count(res), self._origin(ob),
                  meta={**ob.meta, **({"counterexample": res.counterexample} if res.counterexample else {}),
                        **({"reason": res.reason} if getattr(res, "reason", None) else {})},
                  certificate=getattr(res, "certificate", None), obligation=ob)
        self.decided.append(e)
        self._memo[key] = e
        self._append(e)
        self.twins.register(key, e)
        self._store(key, e)
        self.on_event(e.answer, ob)
        return e
