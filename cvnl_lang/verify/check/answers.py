"""The answers a certificate lists, looked up by the statement a step needs, and their re-check.

An answer counts for a step only if its serialised obligation states exactly what the step
needs (statements.mismatch); the step then reads the answer's reported result (PROVED, or a
query's EMPTY / BOUNDED with its bound). Every answer a step used is re-checked afterwards: its
leaves with arb (arb.recheck), and its reported result against what the leaves prove (a reported
sup bound must not be below the leaf certificate's bound; EMPTY needs a certificate without a
bound, i.e. all region leaves).
"""
from __future__ import annotations

from fractions import Fraction

from cvnl_lang.verify.arb.bundle import _leaves
from cvnl_lang.verify.arb.serialize import SerialisationError, deserialize_obligation

from .errors import CheckFailure
from .model import exact
from .statements import mismatch


class Answers:
    def __init__(self, entries: list, base_dir: str):
        self.entries = entries if isinstance(entries, list) else []
        self.base_dir = base_dir
        self.by_id: dict[str, list[int]] = {}
        for k, e in enumerate(self.entries):
            if isinstance(e, dict):
                self.by_id.setdefault(str(e.get("id")), []).append(k)
        self._obs: dict[int, object] = {}
        self.used: dict[int, str] = {}   # entry index -> the step that used it

    def obligation(self, k: int):
        if k not in self._obs:
            try:
                self._obs[k] = deserialize_obligation(self.entries[k].get("obligation") or {})
            except SerialisationError as e:
                self._obs[k] = e
        return self._obs[k]

    def find_optional(self, id_: str, expected: dict, step: str = ""):
        """(entry, obligation) of an answer ``id_`` whose obligation states ``expected``, or None."""
        for k in self.by_id.get(id_, []):
            ob = self.obligation(k)
            if isinstance(ob, Exception):
                continue
            if mismatch(ob, **expected) is None:
                self.used.setdefault(k, step or id_)
                return self.entries[k], ob
        return None

    def find(self, step: str, id_: str, expected: dict):
        found = self.find_optional(id_, expected, step)
        if found is not None:
            return found
        reasons = []
        for k in self.by_id.get(id_, []):
            ob = self.obligation(k)
            reasons.append(str(ob) if isinstance(ob, Exception) else mismatch(ob, **expected))
        why = "; ".join(reasons) if reasons else "the certificate lists no such answer"
        raise CheckFailure(step, f"no answer {id_} states what this step needs ({why})")

    def sup(self, entry: dict, step: str, empty=None) -> Fraction | None:
        """A query's certified upper bound (``empty`` when its region is empty)."""
        ans = entry.get("answer")
        if ans == "EMPTY":
            return empty
        if ans == "BOUNDED":
            return exact(entry.get("bound"), f"bound of {entry.get('id')}")
        raise CheckFailure(step, f"{entry.get('id')} is {ans}, not a certified bound")

    def recheck_used(self, jobs: int = 1, on_item=None) -> list[str]:
        """Failures of the answers the argument used (their leaves and reported results), in the
        order of the certificate's list; ``on_item(id, problem)`` is told of each in that order.
        With ``jobs`` > 1 the leaves of all of them are checked in one pool of worker processes
        (``arb.recheck.recheck_certificates``), each answer's failures as one process finds them."""
        from cvnl_lang.verify.arb.recheck import recheck_certificates
        used = []   # (entry index, entry, the problem found before any leaf is checked)
        pairs = []
        for k in sorted(self.used):
            e, ob = self.entries[k], self.obligation(k)
            cert = _leaves(e, self.base_dir)
            problem = self._result_matches(e, ob, cert)
            used.append((k, e, problem))
            if problem is None:
                pairs.append((ob, cert))
        rechecked = recheck_certificates(pairs, jobs=jobs)
        failures = []
        for k, e, problem in used:
            if problem is None:
                ok, details = next(rechecked)
                if not ok:
                    problem = "; ".join(details.get("failures", [])[:3]) or "re-check failed"
            if on_item is not None:
                on_item(e.get("id"), problem)
            if problem is not None:
                failures.append(f"{self.used[k]}: answer {e.get('id')}: {problem}")
        return failures

    @staticmethod
    def _result_matches(entry: dict, ob, cert) -> str | None:
        if not isinstance(cert, dict):
            return "its leaf certificate is missing"
        ans, cbound = entry.get("answer"), cert.get("bound")
        if ans == "PROVED":
            if ob.bound is None:
                return "a proof without a bound"
            return None   # the leaves are re-checked against the obligation's own bound
        if ans == "EMPTY":
            return None if cbound is None else "reported empty, but its certificate has a bound"
        if ans == "BOUNDED":
            if cbound is None:
                return None   # an empty region: every bound holds
            try:
                if exact(cbound, "bound") > exact(entry.get("bound"), "bound"):
                    return "the reported bound is below what its leaves prove"
            except CheckFailure as f:
                return f.message
            return None
        return f"answer {ans} is no certified result"
