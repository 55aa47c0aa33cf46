"""Scheduling: where and when the verifier decides what the store does not know.

``map_threads`` runs independent items (Step 0's subsystems) side by side when the verifier can
decide queries in parallel (``Verifier.parallel``); ``decide`` times one verifier call and
``decide_many`` one batch (``sup_many`` / ``prove_many``: a process pool or a cluster). Progress
goes to ``on_event(what, ob)``: "running" before an obligation is handed to the verifier, then its
answer. Results always come back in the order of the inputs.

What runs is also told to the command's progress reporter (``cvnl_lang.progress``), output only: the
items done out of all with an ETA, and each verifier call or batch, with an ETA for a batch from the
seconds per obligation of earlier batches of the same kind in this run.
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Sequence

from cvnl_lang import progress
from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.verify.answers.provenance import Provenance
from cvnl_lang.verify.contract import Verifier


class Scheduler:
    def __init__(self, verifier: Verifier, on_event: Callable | None = None):
        self.verifier = verifier
        self.on_event = on_event or (lambda *a: None)
        self._seconds_per: dict[str, tuple[float, int]] = {}   # kind -> (seconds, obligations) so far

    def map_threads(self, fn, items, provenance: Provenance) -> list:
        """[fn(x) for x in items], run in threads when the verifier can decide queries in parallel
        (each thread's queries go to its worker pool or cluster). Results, recorded entries and the
        run's entry list come out in the order of ``items``, as a sequential run gives them."""
        items = list(items)
        with progress.current().activity(f"0/{len(items)} done") as act:
            return self._map_threads(_counted(fn, len(items), act), items, provenance)

    def _map_threads(self, fn, items: list, provenance: Provenance) -> list:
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
        with progress.current().activity(f"{'sup' if ob.is_query else 'proof'} {ob.id}"):
            value = call()
        return value, time.perf_counter() - t0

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
        with progress.current().activity(self._batch_text(obs)) as act:
            act.update(eta_s=self._batch_eta(obs))
            results = call(obs)
        wall = time.perf_counter() - t0
        self._learn(obs, wall)
        dt = wall / len(obs)
        return [(res, dt) for res in results]

    # ---- progress (output only) -----------------------------------------------------------------

    @staticmethod
    def _kinds(obs: Sequence[Obligation]) -> dict[str, int]:
        kinds: dict[str, int] = {}
        for ob in obs:
            kinds[ob.kind] = kinds.get(ob.kind, 0) + 1
        return kinds

    def _batch_text(self, obs: Sequence[Obligation]) -> str:
        batch = progress.current().count("batch")
        kinds = ", ".join(f"{n} {k}" for k, n in self._kinds(obs).items())
        return f"batch {batch}: {kinds} ({len(obs)} obligations)"

    def _batch_eta(self, obs: Sequence[Obligation]) -> float | None:
        """The batch's seconds at the pace of this run's earlier batches of the same kinds (None
        while a kind has no batch behind it)."""
        total = 0.0
        for kind, n in self._kinds(obs).items():
            seconds, count = self._seconds_per.get(kind, (0.0, 0))
            if not count:
                return None
            total += n * seconds / count
        return total

    def _learn(self, obs: Sequence[Obligation], wall: float) -> None:
        share = wall / len(obs)
        for kind, n in self._kinds(obs).items():
            seconds, count = self._seconds_per.get(kind, (0.0, 0))
            self._seconds_per[kind] = (seconds + share * n, count + n)

    def done(self, what, ob: Obligation) -> None:
        self.on_event(what, ob)


def _counted(fn, total: int, act):
    """fn, telling ``act`` how many of ``total`` items are done, with an ETA at the pace so far."""
    import threading
    lock, done, t0 = threading.Lock(), [0], time.perf_counter()

    def run(x):
        value = fn(x)
        with lock:
            done[0] += 1
            elapsed = time.perf_counter() - t0
            act.update(f"{done[0]}/{total} done", progress.eta_from_rate(done[0], total, elapsed))
        return value
    return run
