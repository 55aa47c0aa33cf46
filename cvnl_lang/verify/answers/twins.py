"""Twin obligations: equal up to the names of their variables and networks.

Identical subsystems (vdp10 has μ = 0.81 and μ = 1.7 twice, with one trained network each) ask
Step 0 the same questions under other names. Deciding one and renaming its answer is sound: the
leaf boxes of a branch-and-bound certificate are positional, every leaf test is the same
floating-point computation on the same numbers, and the renamed certificate is the twin's own
obligation's certificate (``cvnlc recheck`` re-checks it as such).

Only single-certificate answers (format cvnl.bnb with its own leaves) are shared; product
certificates of separable obligations name sub-expressions and are decided normally.
"""
from __future__ import annotations

import hashlib
import json
import threading
from pathlib import Path

import sympy as sp
from sympy.core.function import AppliedUndef

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.verify.contract import Answer

# answers a twin may take over (with their leaf certificate; UNKNOWN is retried, REFUTED has no leaves)
SHARED_ANSWERS = (Answer.PROVED, Answer.BOUNDED, Answer.EMPTY)


def canonical_key(ob: Obligation) -> str | None:
    """A digest equal for obligations that differ only in variable and network names (and in
    id, origin and meta); None when the obligation is not one we share (a network input that is
    not one of its variables, say)."""
    pos = {v: sp.Symbol(f"_v{k}", real=True) for k, v in enumerate(ob.variables)}
    nets = {}
    for name, fn in ob.functions.items():
        if any(x not in pos for x in fn.inputs):
            return None
        nets[name] = sp.Function("_N" + fn.digest()[:16])

    def canon(e):
        e = sp.sympify(e).xreplace(pos)
        if nets:
            e = e.replace(lambda a: isinstance(a, AppliedUndef) and a.func.__name__ in nets,
                          lambda a: nets[a.func.__name__](*a.args))
        return str(e)

    h = hashlib.sha256()
    h.update(ob.kind.encode())
    h.update(repr([(str(ob.box[v][0]), str(ob.box[v][1])) for v in ob.variables]).encode())
    for c in ob.region:
        h.update(f"{canon(c.expr)}|{c.lo}|{c.hi}".encode())
    h.update(canon(ob.goal).encode())
    h.update(str(ob.bound).encode())
    for name in sorted(nets):  # each network's inputs, positionally
        h.update(f"{nets[name].__name__}{[str(pos[x]) for x in ob.functions[name].inputs]}".encode())
    return h.hexdigest()[:24]


def shareable(certificate) -> bool:
    return isinstance(certificate, dict) and "leaves" in certificate and "factors" not in certificate


def renamed_certificate(certificate: dict, ob: Obligation) -> dict:
    """The twin's certificate as the certificate of ``ob`` (same leaves, tests and bound)."""
    return {**certificate, "obligation": ob.id, "variables": [str(v) for v in ob.variables]}


class TwinRegistry:
    """The ledger's record of decided answers by canonical digest, and of digests being decided
    right now by some thread (a twin's query then waits for that answer instead of repeating it)."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.renamed = 0
        self._decided: dict[str, tuple] = {}        # digest -> (entry, its cache key)
        self._inflight: dict[str, threading.Event] = {}
        self._digest_of: dict[str, str | None] = {}
        self._lock = threading.Lock()

    def digest(self, key: str, ob: Obligation) -> str | None:
        # only obligations decided with one plain certificate (fewer than three variables: never
        # split as separable) share answers
        if not self.enabled or len(ob.variables) >= 3:
            return None
        if key not in self._digest_of:
            self._digest_of[key] = canonical_key(ob)
        return self._digest_of[key]

    def register(self, key: str, entry) -> None:
        if entry.answer in SHARED_ANSWERS and shareable(entry.certificate):
            d = self.digest(key, entry.obligation)
            if d is not None:
                with self._lock:
                    self._decided.setdefault(d, (entry, key))

    def twin_of(self, key: str, ob: Obligation, cache_dir: Path | None):
        """(the twin's entry, ``ob``'s renamed certificate), or None; waits while a twin is being decided."""
        d = self.digest(key, ob)
        if d is None:
            return None
        with self._lock:
            waiting = self._inflight.get(d)
        if waiting is not None:
            waiting.wait()
        with self._lock:
            rec = self._decided.get(d)
        if rec is None:
            return None
        twin, twin_key = rec
        cert = twin.certificate
        if cert is None and cache_dir is not None:  # its leaves were moved to the answer cache
            try:
                cert = json.loads((cache_dir / f"{twin_key}.json").read_text()).get("certificate")
            except (OSError, ValueError):
                cert = None
        if cert is None:
            return None
        self.renamed += 1
        return twin, renamed_certificate(cert, ob)

    def claim(self, key: str, ob: Obligation):
        """Mark ``ob``'s digest as being decided by this thread; returns the release function."""
        d = self.digest(key, ob)
        if d is None:
            return lambda: None
        with self._lock:
            if d in self._inflight:
                return lambda: None
            ev = self._inflight[d] = threading.Event()

        def release():
            with self._lock:
                self._inflight.pop(d, None)
            ev.set()
        return release
