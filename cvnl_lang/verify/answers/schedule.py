"""Scheduling: where and when the verifier decides what the store does not know.

``map_threads`` runs independent items (Step 0's subsystems) side by side when the verifier can
decide queries in parallel (``Verifier.parallel``); ``decide`` times one verifier call and
``decide_many`` one batch (``sup_many`` / ``prove_many``: a process pool or a cluster). Progress
goes to ``on_event(what, ob)``: "running" before an obligation is handed to the verifier, then its
answer. Results always come back in the order of the inputs.
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Sequence

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.verify.answers.provenance import Provenance
from cvnl_lang.verify.contract import Verifier


class Scheduler:
    def __init__(self, verifier: Verifier, on_event: Callable | None = None):
        self.verifier = verifier
        self.on_event = on_event or (lambda *a: None)

    def map_threads(self, fn, items, provenance: Provenance) -> list:
        """[fn(x) for x in items], run in threads when the verifier can decide queries in parallel
        (each thread's queries go to its worker pool or cluster). Results, recorded entries and the
        run's entry list come out in the order of ``items``, as a sequential run gives them."""
        items = list(items)
        n = int(self.verifier.parallel)
        if n <= 1 or len(items) <= 1:
            return [fn(x) for x in items]
        self.verifier.start()   # from this (the calling) thread, before any worker thread exists
        outer = provenance.open_recorders()

        def run(x):
            with provenance.thread_scope() as (used, new):
                return fn(x), used, new

        with ThreadPoolExecutor(max_workers=min(n, len(items))) as pool:
            done = list(pool.map(run, items))
        out = []
        for value, used, new in done:
            provenance.merge(outer, used, new)
            out.append(value)
        return out

    def decide(self, ob: Obligation, call: Callable[[], object]):
        """(call(), seconds it took): one obligation, announced as running."""
        self.on_event("running", ob)
        t0 = time.perf_counter()
        return call(), time.perf_counter() - t0

    def decide_many(self, obs: Sequence[Obligation], call: Callable[[list], list]) -> list[tuple[object, float]]:
        """[(result, seconds)] of one batch ``call(obs)``, each obligation announced as running;
        the batch's wall time is shared out equally. [] for fewer than two obligations (the caller
        decides those one by one)."""
        obs = list(obs)
        if len(obs) <= 1:
            return []
        for ob in obs:
            self.on_event("running", ob)
        t0 = time.perf_counter()
        results = call(obs)
        dt = (time.perf_counter() - t0) / len(obs)
        return [(res, dt) for res in results]

    def done(self, what, ob: Obligation) -> None:
        self.on_event(what, ob)
