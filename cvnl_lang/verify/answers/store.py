"""The answer store: every answer of a run by ``obligation_key``, an optional disk cache of them,
and answers shared between twin obligations (``twins.py``).

An answer is found in this order: decided earlier in this run (the memo), stored in the cache
(``cache/<key>.json``, one JSON file per obligation digest, so a killed run resumes and an edited
model recomputes only the obligations whose content changed), or renamed from a twin's. UNKNOWN
answers are never cached: the next run retries them.
"""
from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.fsutil import atomic_write_text
from cvnl_lang.verify.answers.entry import Entry, origin_json
from cvnl_lang.verify.answers.twins import TwinRegistry
from cvnl_lang.verify.contract import Answer


class AnswerStore:
    """Answers by content key. ``solver``: only cached answers of this solver are reused.
    ``on_new(entry)``: told of each entry that enters the run (decided, read from the cache, or
    renamed from a twin), once; memo hits are not new."""

    def __init__(self, solver: str, cache_dir=None, twins: bool = True,
                 on_new: Callable[[Entry], None] | None = None):
        self.solver = solver
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.on_new = on_new or (lambda e: None)
        self.hits = 0          # memo hits of single lookups (``find``)
        self.cached = 0        # answers read from the cache
        self.decided: list[Entry] = []  # answers the verifier computed in this run (not memo, cache or twin)
        self._memo: dict[str, Entry] = {}
        self.twins = TwinRegistry(enabled=twins)

    @property
    def twinned(self) -> int:
        return self.twins.renamed

    def get(self, key: str) -> Entry | None:
        """The answer decided for ``key`` in this run, or None (not counted as a hit)."""
        return self._memo.get(key)

    def find(self, key: str, ob: Obligation) -> Entry | None:
        """The answer already decided in this run (a hit), stored in the cache or decided for a twin; or None."""
        if key in self._memo:
            self.hits += 1
            return self._memo[key]
        hit = self._load(key, ob)
        if hit is None:
            hit = self._from_twin(key, ob)
        return hit

    def todo(self, keys: list[str], obs: list[Obligation]) -> list[int]:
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

    @contextmanager
    def deciding(self, key: str, ob: Obligation):
        """While ``ob`` is being decided, its twins' lookups wait for its answer instead of repeating it."""
        release = self.twins.claim(key, ob)
        try:
            yield
        finally:
            release()

    def add(self, key: str, e: Entry) -> Entry:
        """Record an answer the verifier decided: memo, twins, cache. The entry names the solver
        that decided it (the cache hands an answer back only to a verifier of that name)."""
        e.solver, e.key = self.solver, key
        self.decided.append(e)
        self._memo[key] = e
        self.on_new(e)
        self.twins.register(key, e)
        self._save(key, e)
        return e

    def _load(self, key: str, ob: Obligation) -> Entry | None:
        if self.cache_dir is None:
            return None
        path = self.cache_dir / f"{key}.json"
        try:
            d = json.loads(path.read_text())
            answer = Answer(d["answer"])
        except (OSError, ValueError):
            return None
        if d.get("solver") != self.solver:
            return None
        e = Entry(d["id"], d["kind"], d["query"], answer, d["bound"], d["lower"], d["time_s"], d["leaves"],
                  d["origin"], d.get("solver", "builtin"), d.get("meta", {}), None, ob,
                  certificate_file=f"cache/{key}.json" if d.get("certificate") is not None else None, key=key)
        self.cached += 1
        self._memo[key] = e
        self.on_new(e)
        return e

    def _save(self, key: str, e: Entry) -> None:
        if self.cache_dir is None or e.answer == Answer.UNKNOWN:  # unknowns are retried on the next run
            return
        atomic_write_text(self.cache_dir / f"{key}.json", json.dumps(e.to_json(with_leaves=True)))
        if e.certificate is not None:  # memory stays bounded: the leaves are on disk from now on
            e.certificate, e.certificate_file = None, f"cache/{key}.json"

    def _from_twin(self, key: str, ob: Obligation) -> Entry | None:
        """An entry for ``ob`` renamed from its decided twin's (None if there is none)."""
        found = self.twins.twin_of(key, ob, self.cache_dir)
        if found is None:
            return None
        twin, cert = found
        e = Entry(ob.id, ob.kind, twin.query, twin.answer, twin.bound, twin.lower, 0.0, twin.leaves,
                  origin_json(ob), twin.solver, {**ob.meta, "twin_of": twin.id}, cert, ob, key=key)
        self._memo[key] = e
        self.on_new(e)
        self._save(key, e)
        return e
