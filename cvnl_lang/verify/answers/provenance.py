"""Provenance: which answers a step rests on, and the run's list of answers in order.

A step opens ``recording()`` around its queries; every entry it then uses (new, cached, twinned or
a memo hit) is added to that recording and to every enclosing one of the same thread, so a step
can say exactly which answers its levels rest on. Recordings are per thread: inside
``Scheduler.map_threads`` each item's thread records into its own lists, which are merged into the
caller's recordings and the run's entry list afterwards, in the order of the items, as a
sequential run would have produced them.
"""
from __future__ import annotations

import threading
from contextlib import contextmanager

from cvnl_lang.verify.answers.entry import Entry


class _ThreadState(threading.local):
    """Per thread: the open recordings (innermost last), and, inside ``map_threads``, the entries
    that entered the run in this thread's item so far (None outside)."""

    def __init__(self):
        self.recorders: list[list[Entry]] = []
        self.pending: list[Entry] | None = None


class Recording:
    """The entries used while it is open (``entries``, in order of use; repeats kept)."""

    def __init__(self, provenance: "Provenance"):
        self._provenance = provenance
        self.entries: list[Entry] = []

    def __enter__(self) -> "Recording":
        self._provenance._state.recorders.append(self.entries)
        return self

    def __exit__(self, *exc) -> bool:
        # by identity: list.remove compares by equality, and an enclosing recorder holding
        # the same entries so far (a thread's first recording) would be closed instead
        stack = self._provenance._state.recorders
        del stack[next(i for i, r in enumerate(stack) if r is self.entries)]
        return False


class Provenance:
    def __init__(self):
        self.entries: list[Entry] = []   # every entry that entered the run, in first-use order
        self._state = _ThreadState()

    def recording(self) -> Recording:
        return Recording(self)

    def add(self, e: Entry) -> None:
        """``e`` enters the run (decided, cached or twinned): it joins the run's entry list."""
        pending = self._state.pending
        (pending if pending is not None else self.entries).append(e)

    def touch(self, e: Entry) -> Entry:
        """``e`` is used: every open recording of this thread gets it."""
        for r in self._state.recorders:
            r.append(e)
        return e

    def open_recorders(self) -> list[list[Entry]]:
        """This thread's open recordings (to merge a ``thread_scope``'s entries into later)."""
        return list(self._state.recorders)

    @contextmanager
    def thread_scope(self):
        """Inside a worker thread of ``map_threads``: yields (used, new), the entries this item uses
        and the entries it brings into the run, collected apart from every other thread's."""
        used: list[Entry] = []
        new: list[Entry] = []
        self._state.recorders, self._state.pending = [used], new
        try:
            yield used, new
        finally:
            self._state.recorders, self._state.pending = [], None

    def merge(self, recorders: list[list[Entry]], used: list[Entry], new: list[Entry]) -> None:
        """A finished ``thread_scope``'s entries into ``recorders`` (the caller's ``open_recorders``)
        and into the run (this thread's pending list inside an enclosing scope, else the run's list)."""
        for r in recorders:
            r.extend(used)
        for e in new:
            self.add(e)
