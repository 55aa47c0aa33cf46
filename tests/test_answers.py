"""The answers package: the store (memo, disk cache, twins), provenance (recordings, also across
threads) and scheduling (batches and threads, results in input order), behind the Ledger facade."""
from __future__ import annotations

import json
import math
import threading
import time
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.compiler.obligation import Constraint, NeuralFunction, Obligation
from cvnl_lang.verify.answers.entry import obligation_key
from cvnl_lang.verify.answers.ledger import Ledger
from cvnl_lang.verify.answers.schedule import Scheduler
from cvnl_lang.verify.contract import Answer, ProofResult, SerialVerifier, Status, SupResult

x, y, z = sp.Symbol("A.x1", real=True), sp.Symbol("A.x2", real=True), sp.Symbol("B.x1", real=True)
BOX = {x: (Fraction(-1), Fraction(1)), y: (Fraction(-1, 2), Fraction(2))}


class Fake(SerialVerifier):
    """Answers from the obligation's meta: sup = meta["value"] (None: no bound, UNKNOWN), a claim
    holds iff meta["holds"]; records every call and batch, optionally sleeping meta["sleep"] s.
    Named "builtin": decided entries record the deciding solver's name, and the cache only
    hands an answer back to a verifier of the recorded name."""

    name = "builtin"

    def __init__(self, parallel: int = 1):
        self.parallel = parallel
        self.calls: list[str] = []
        self.batches: list[list[str]] = []
        self.started = 0
        self._lock = threading.Lock()

    def start(self):
        self.started += 1

    def _called(self, ob):
        with self._lock:
            self.calls.append(ob.id)
        time.sleep(ob.meta.get("sleep", 0.0))

    def sup(self, ob, tol):
        self._called(ob)
        value = ob.meta.get("value")
        if value is None:
            return SupResult(math.inf, None, leaves=7)
        cert = {"format": "fake", "obligation": ob.id, "variables": [str(v) for v in ob.variables], "leaves": "AA=="}
        return SupResult(value, value - 0.25, certificate=cert, leaves=4)

    def sup_many(self, obs, tol):
        self.batches.append([o.id for o in obs])
        return super().sup_many(obs, tol)

    def prove(self, ob, max_boxes=None):
        self._called(ob)
        if ob.meta.get("holds"):
            return ProofResult(Status.PROVED, leaves=2)
        return ProofResult(Status.REFUTED, counterexample={"A.x1": 0.5}, leaves=3)

    def prove_many(self, obs, max_boxes=None):
        self.batches.append([o.id for o in obs])
        return super().prove_many(obs, max_boxes)


def q(id_, value=0.5, var=x, **meta):
    return Obligation(id_, "box", (var,), {var: (Fraction(-1), Fraction(1))}, (Constraint(var ** 2, None, Fraction(1)),),
                      var ** 3, None, meta={"value": value, **meta})


def claim(id_, holds=True, bound=Fraction(2)):
    return Obligation(id_, "local", (x,), {x: (Fraction(-1), Fraction(1))}, (), x, bound, meta={"holds": holds})


# ---- the cache key -------------------------------------------------------------------------------

def _net():
    W0 = (np.arange(6, dtype=float).reshape(3, 2) - 2.5) / 4
    return NeuralFunction("V_A", (x, y), ((W0, np.array([0.125, -0.25, 0.5])),
                                          (np.array([[0.5, -1.0, 0.75]]), np.array([0.0625]))))


def test_obligation_keys_are_those_of_existing_caches():
    """Digests computed before the ledger was split: an existing answer cache must still hit."""
    nf = _net()
    V = nf.applied()
    obs = [
        Obligation("q.poly", "box", (x, y), dict(BOX), (Constraint(x ** 2 + y ** 2, None, Fraction(1)),),
                   x * y - sp.Rational(1, 3) * y, None),
        Obligation("p.poly", "local", (x, y), dict(BOX), (Constraint(x ** 2 + y ** 2, None, Fraction(1)),),
                   x * y - sp.Rational(1, 3) * y, Fraction(7, 5)),
        Obligation("q.neural", "neural_roa", (x, y), dict(BOX), (Constraint(V, Fraction(1, 10), None),),
                   sp.Derivative(V, x) * y + V, None, functions={"V_A": nf}, meta={"subsystem": "A"}),
        Obligation("q.extra", "gain", (x,), {x: (Fraction(0), Fraction(1, 3)), z: (Fraction(-2), Fraction(2))},
                   (), sp.Float(0.1) * x + sp.sin(z), None),
    ]
    assert {ob.id: obligation_key(ob) for ob in obs} == {
        "q.poly": "7fcc02716fe3156b881872ad",
        "p.poly": "afe51ebc179ef1048eaac557",
        "q.neural": "1c3ed4ca3832f48f24fd2467",
        "q.extra": "139a0bc69bfdc49f6ccb75c8",
    }


# ---- the store -----------------------------------------------------------------------------------

def test_a_repeated_query_is_a_memo_hit():
    v = Fake()
    ledger = Ledger(v)
    first = ledger.sup(q("a"))
    again = ledger.sup(q("a"))
    assert again is first and v.calls == ["a"]
    assert ledger.hits == 1 and ledger.entries == [first] and ledger.decided == [first]
    assert (first.answer, first.bound, first.lower, first.leaves) == (Answer.BOUNDED, "1/2", "1/4", 4)


def test_answers_round_trip_through_the_disk_cache(tmp_path):
    ob = q("a", 0.75)
    ledger = Ledger(Fake(), cache_dir=tmp_path / "cache")
    e = ledger.sup(ob)
    path = tmp_path / "cache" / f"{obligation_key(ob)}.json"
    stored = json.loads(path.read_text())
    assert stored["answer"] == "BOUNDED" and stored["certificate"]["obligation"] == "a"
    # the leaves now live in the cache file, not in memory
    assert e.certificate is None and e.certificate_file == f"cache/{obligation_key(ob)}.json"

    v2 = Fake()
    again = Ledger(v2, cache_dir=tmp_path / "cache")
    e2 = again.sup(ob)
    assert v2.calls == [] and again.cached == 1 and again.decided == []
    assert e2.to_json() == e.to_json() and e2.answer is Answer.BOUNDED

    class Other(Fake):
        name = "other"
    v3 = Other()
    e3 = Ledger(v3, cache_dir=tmp_path / "cache").sup(ob)
    assert v3.calls == ["a"]  # another solver's cached answer is not reused
    assert (e.solver, e3.solver) == ("builtin", "other")  # each answer names the solver that decided it
    v4 = Other()
    Ledger(v4, cache_dir=tmp_path / "cache").sup(ob)
    assert v4.calls == []  # ... and is reused by that solver


def test_unknown_answers_are_not_cached(tmp_path):
    ob = q("a", None)
    e = Ledger(Fake(), cache_dir=tmp_path / "cache").sup(ob)
    assert e.answer == Answer.UNKNOWN and e.bound is None and e.lower is None and e.leaves == 7
    assert not list((tmp_path / "cache").glob("*.json"))
    v2 = Fake()
    Ledger(v2, cache_dir=tmp_path / "cache").sup(ob)
    assert v2.calls == ["a"]


def test_proofs_are_entries_with_their_counterexample():
    v = Fake()
    ledger = Ledger(v)
    ok, bad = ledger.prove_many([claim("p", True), claim("r", False, Fraction(1, 2))], max_boxes=10)
    assert v.batches == [["p", "r"]]
    assert (ok.answer, ok.bound, ok.query, ok.leaves) == (Answer.PROVED, "2", False, 2)
    assert bad.answer == Answer.REFUTED and bad.meta["counterexample"] == {"A.x1": 0.5}


def test_a_twin_takes_its_answer_renamed():
    xc = sp.Symbol("C.x1", real=True)
    v = Fake()
    ledger = Ledger(v)
    a = ledger.sup(q("iso.A"))
    c = ledger.sup(q("iso.C", var=xc))
    assert v.calls == ["iso.A"] and ledger.twinned == 1
    assert c.meta["twin_of"] == "iso.A" and (c.answer, c.bound, c.leaves) == (a.answer, a.bound, a.leaves)
    assert c.certificate["obligation"] == "iso.C" and c.certificate["variables"] == ["C.x1"]
    assert ledger.entries == [a, c] and ledger.decided == [a]


def test_twins_within_a_batch_are_decided_once():
    xc = sp.Symbol("C.x1", real=True)
    v = Fake()
    ledger = Ledger(v)
    other = Obligation("other", "box", (z,), {z: (Fraction(-2), Fraction(2))}, (), z, None, meta={"value": 2.0})
    out = ledger.sup_many([q("iso.A"), q("iso.C", var=xc), other])
    assert v.batches == [["iso.A", "other"]]
    assert [e.id for e in out] == ["iso.A", "iso.C", "other"] and out[1].meta["twin_of"] == "iso.A"


# ---- provenance ----------------------------------------------------------------------------------

def test_nested_recordings_hold_what_was_used_inside_them():
    ledger = Ledger(Fake(), twins=False)
    with ledger.recording() as outer:
        with ledger.recording() as inner:
            first = ledger.sup(q("a"))
        assert outer.entries == inner.entries == [first]
        second = ledger.sup(q("b"))
        with ledger.recording() as hit:
            assert ledger.sup(q("a")) is first   # a memo hit is a use too
    assert inner.entries == [first] and hit.entries == [first]
    assert outer.entries == [first, second, first]
    assert ledger.entries == [first, second]


def test_recordings_inside_threads_come_out_in_input_order():
    v = Fake(parallel=3)
    ledger = Ledger(v, twins=False)   # the queries differ only in name: twins would share answers

    def one(k):  # later items finish first
        with ledger.recording() as rec:
            ledger.sup(q(f"own{k}", sleep=0.05 * (3 - k)))
            ledger.sup(q(f"more{k}"))
        return k, [e.id for e in rec.entries]

    with ledger.recording() as outer:
        out = ledger.map_threads(one, [0, 1, 2])
    assert v.started == 1
    assert out == [(k, [f"own{k}", f"more{k}"]) for k in range(3)]
    order = [f"{w}{k}" for k in range(3) for w in ("own", "more")]
    assert [e.id for e in outer.entries] == order and [e.id for e in ledger.entries] == order
    assert sorted(v.calls) == sorted(order) and v.calls != order   # they did run side by side


# ---- scheduling ----------------------------------------------------------------------------------

def test_batches_answer_in_input_order_and_skip_what_is_known():
    events = []
    v = Fake()
    ledger = Ledger(v, on_event=lambda what, ob: events.append((str(what), ob.id)), twins=False)
    known = ledger.sup(q("b", 0.125))
    events.clear()
    out = ledger.sup_many([q("a"), q("b", 0.125), q("c", None)])
    assert v.batches == [["a", "c"]]
    assert [e.id for e in out] == ["a", "b", "c"] and out[1] is known
    assert [e.answer for e in out] == [Answer.BOUNDED, Answer.BOUNDED, Answer.UNKNOWN]
    assert events == [("running", "a"), ("running", "c"), ("BOUNDED", "a"), ("UNKNOWN", "c")]
    # one unknown obligation left: decided on its own, not as a batch
    ledger.sup_many([q("a"), q("d")])
    assert v.batches == [["a", "c"]] and v.calls[-1] == "d"


def test_map_threads_keeps_input_order_and_runs_inline_without_parallelism():
    def slow(k):
        time.sleep(0.02 * (4 - k))
        return k * k, threading.current_thread().name

    threaded = Scheduler(Fake(parallel=4)).map_threads(slow, range(5), Ledger(Fake()).provenance)
    assert [r for r, _ in threaded] == [0, 1, 4, 9, 16]
    assert any(name != threading.main_thread().name for _, name in threaded)
    inline = Scheduler(Fake(parallel=1)).map_threads(slow, range(5), Ledger(Fake()).provenance)
    assert inline == [(k * k, threading.main_thread().name) for k in range(5)]


def test_decide_many_shares_the_batch_time_and_leaves_single_obligations_to_the_caller():
    s = Scheduler(Fake())
    assert s.decide_many([q("a")], lambda obs: pytest.fail("a batch of one")) == []
    out = s.decide_many([q("a"), q("b")], lambda obs: [o.id for o in obs])
    assert [r for r, _ in out] == ["a", "b"] and out[0][1] == out[1][1] >= 0
