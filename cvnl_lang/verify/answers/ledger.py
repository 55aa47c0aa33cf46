"""The ledger: every query and obligation the pipeline decides, memoised by content.

The steps' one door to a verifier. It composes three parts:

* ``store.AnswerStore``: answers by ``obligation_key`` (memo, disk cache, twins), so a level search
  that revisits a level, a resumed run and a twin subsystem reuse earlier answers;
* ``provenance.Provenance``: which answers each step rests on (``recording()``) and the run's
  entries in order;
* ``schedule.Scheduler``: the verifier calls (one, a batch, items in threads) and progress events.

The certificate is written from the entries (``entry.Entry``).
"""
from __future__ import annotations

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.verify.answers.entry import Entry, obligation_key, proof_entry, sup_entry
from cvnl_lang.verify.answers.provenance import Provenance, Recording
from cvnl_lang.verify.answers.schedule import Scheduler
from cvnl_lang.verify.answers.store import AnswerStore
from cvnl_lang.verify.contract import Verifier, require_verifier

__all__ = ["Ledger", "Entry", "obligation_key"]


class Ledger:
    """Decides queries/obligations through a verifier and remembers every answer."""

    def __init__(self, verifier: Verifier, tol: float = 1e-4, cache_dir=None, on_event=None, twins: bool = True):
        require_verifier(verifier)
        self.verifier = verifier
        self.tol = tol
        self.provenance = Provenance()
        # twins: answers shared by obligations equal up to names (identical subsystems; see twins.py)
        self.store = AnswerStore(verifier.name, cache_dir, twins=twins, on_new=self.provenance.add)
        self.schedule = Scheduler(verifier, on_event)

    # ---- what the steps and reports read --------------------------------------------------------

    @property
    def entries(self) -> list[Entry]:
        """Every entry of the run (decided, cached or twinned), in first-use order."""
        return self.provenance.entries

    @property
    def decided(self) -> list[Entry]:
        """The answers the verifier computed in this run (not memo, cache or twin)."""
        return self.store.decided

    @property
    def hits(self) -> int:
        return self.store.hits

    @property
    def cached(self) -> int:
        return self.store.cached

    @property
    def twinned(self) -> int:
        return self.store.twinned

    @property
    def cache_dir(self):
        return self.store.cache_dir

    @property
    def twins(self):
        return self.store.twins

    def recording(self) -> Recording:
        """Context manager collecting every entry used inside it (memo hits included), so a step
        can say exactly which answers its levels rest on."""
        return self.provenance.recording()

    def map_threads(self, fn, items) -> list:
        """[fn(x) for x in items], in threads when the verifier decides queries in parallel; results,
        recordings and entries in the order of ``items`` (``Scheduler.map_threads``)."""
        return self.schedule.map_threads(fn, items, self.provenance)

    # ---- deciding -------------------------------------------------------------------------------

    def _known(self, ob: Obligation) -> tuple[str, Entry | None]:
        """(digest, the answer already decided in this run, stored in the cache or decided for a
        twin, or None)."""
        key = obligation_key(ob)
        hit = self.store.find(key, ob)
        return key, (self.provenance.touch(hit) if hit is not None else None)

    def _add(self, key: str, ob: Obligation, e: Entry) -> Entry:
        self.store.add(key, e)
        self.schedule.done(e.answer, ob)
        return e

    def _many(self, obs: list[Obligation], call, entry_of, single) -> list[Entry]:
        """Decide what the store does not know in one verifier batch ``call(obs)``, then every
        obligation's entry in order: from the store, else ``single(ob)`` (a lone obligation, or a
        twin of one in the batch, renamed from its answer)."""
        keys = [obligation_key(ob) for ob in obs]
        todo = self.store.todo(keys, obs)
        for i, (res, dt) in zip(todo, self.schedule.decide_many([obs[i] for i in todo], call)):
            self._add(keys[i], obs[i], entry_of(obs[i], res, dt))
        out = []
        for k, ob in zip(keys, obs):
            e = self.store.get(k)
            out.append(self.provenance.touch(e) if e is not None else single(ob))
        return out

    def sup(self, ob: Obligation, tol: float | None = None) -> Entry:
        """Certified upper bound of sup goal over the region (answer BOUNDED or EMPTY, else UNKNOWN)."""
        key, known = self._known(ob)
        if known is not None:
            return known
        tol = tol if tol is not None else self.tol
        with self.store.deciding(key, ob):
            res, dt = self.schedule.decide(ob, lambda: self.verifier.sup(ob, tol))
            return self.provenance.touch(self._add(key, ob, sup_entry(ob, res, dt)))

    def sup_many(self, obs: list[Obligation], tol: float | None = None) -> list[Entry]:
        """``sup`` of independent queries; the verifier may decide the unanswered ones in parallel
        (``verifier.sup_many``: a process pool, or a Dask cluster)."""
        tol = tol if tol is not None else self.tol
        return self._many(obs, lambda batch: self.verifier.sup_many(batch, tol), sup_entry,
                          lambda ob: self.sup(ob, tol))

    def prove(self, ob: Obligation, max_boxes: int | None = None) -> Entry:
        """Decide ``goal <= bound`` (answer PROVED, REFUTED or UNKNOWN); ``max_boxes`` caps the
        verifier's box budget for this claim."""
        key, known = self._known(ob)
        if known is not None:
            return known
        with self.store.deciding(key, ob):
            res, dt = self.schedule.decide(ob, lambda: self.verifier.prove(ob, max_boxes=max_boxes))
            return self.provenance.touch(self._add(key, ob, proof_entry(ob, res, dt)))

    def prove_many(self, obs: list[Obligation], max_boxes: int | None = None) -> list[Entry]:
        """``prove`` of independent obligations, in parallel where the verifier can."""
        return self._many(obs, lambda batch: self.verifier.prove_many(batch, max_boxes=max_boxes), proof_entry,
                          lambda ob: self.prove(ob, max_boxes=max_boxes))
