"""The verifier contract: what the pipeline asks of a verifier, and what it gets back.

A verifier decides two kinds of obligation (``cvnl_lang.compiler.obligation``):

* ``sup(ob, tol) -> SupResult`` for a query (``ob.bound is None``): a certified upper bound of
  ``sup goal`` over the region, within about ``tol`` of the truth when the verifier converges;
* ``prove(ob, max_boxes=None) -> ProofResult`` for a claim ``goal <= bound`` on the region.

``sup_many`` / ``prove_many`` decide independent obligations and return the results in the order
given (a verifier may run them in parallel: a process pool, a Dask cluster). ``parallel`` says how
many queries may usefully run at once: the pipeline sizes its thread pools by it, and calls
``start()`` from the main thread before its first worker thread (a verifier that forks processes
does it there). ``close()`` releases what ``start`` or the queries acquired. ``name`` is the
solver recorded with each answer; the answer cache only reuses answers of the same solver.

Soundness is the verifier's side of the contract: a finite ``SupResult.upper`` must bound the
supremum, ``lower`` must be the value at a feasible point, and PROVED / REFUTED must be certain.
Anything less certain is UNKNOWN (with a ``reason``); an estimator that certifies nothing (the
numeric grid) may only steer searches and never answers a ledger whose entries enter a certificate.

Statuses are ``str`` enums: they compare equal to, hash like, and serialise (``json``, ``str``,
f-strings) exactly as the plain strings "PROVED", "BOUNDED", ... that certificates, the answer
cache and the independent checker (which compares JSON strings and does not import this) use.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Protocol, Sequence, runtime_checkable


class _Text(str, enum.Enum):
    """A str enum whose members print and format as their value (``str(Status.PROVED) == "PROVED"``),
    as ``enum.StrEnum`` does; a plain (str, Enum) would print "Status.PROVED" in f-strings."""

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


class Status(_Text):
    """What a solver says about a claim ``goal <= bound``. The external runners' answers
    (``runners.answer.Answer.kind``) use all six; a ``ProofResult`` only the first three."""

    PROVED = "PROVED"          # certain: the claim holds on the whole region
    REFUTED = "REFUTED"        # certain: a region point violates it (``counterexample``)
    UNKNOWN = "UNKNOWN"        # no conclusion (budget, timeout, an unconfirmed violation, ...)
    TIMEOUT = "TIMEOUT"        # an external solver ran out of time
    ERROR = "ERROR"            # an external solver failed
    DELTA_SAT = "DELTA_SAT"    # a delta-complete solver's candidate counterexample: never a proof or a refutation


# the statuses a ProofResult may carry: a verifier reports TIMEOUT, ERROR and DELTA_SAT of a solver
# it runs as UNKNOWN with the solver's answer as the reason (the ledger caches all but UNKNOWN)
PROOF_STATUSES = (Status.PROVED, Status.REFUTED, Status.UNKNOWN)


class Answer(_Text):
    """What the ledger records for one obligation (``Entry.answer``, "answer" in certificate.json)."""

    PROVED = "PROVED"          # a claim: proved
    REFUTED = "REFUTED"        # a claim: refuted
    UNKNOWN = "UNKNOWN"        # either kind: undecided (never cached: the next run retries it)
    BOUNDED = "BOUNDED"        # a query: a certified finite upper bound (``Entry.bound``)
    EMPTY = "EMPTY"            # a query: the region has no point

    @classmethod
    def of_proof(cls, status: Status) -> "Answer":
        return cls(Status(status).value)


@dataclass
class SupResult:
    """Certified bounds of sup goal over the region: ``lower <= sup <= upper``.

    upper: sound (``sup <= upper``); ``inf`` or NaN when no finite bound was certified.
    lower: the goal's certified lower enclosure at a feasible point (so ``lower <= sup``), or None
        when no feasible point was found (-inf and NaN are read as None).
    empty: the region has no point (``upper`` and ``lower`` then say nothing).
    certificate: the leaf certificate (``bnb_format``, or a product of them) that re-establishes
        ``upper`` independently, or None.
    leaves: the leaf boxes behind the answer: the certificate's, else the boxes the search processed.
    """

    upper: float
    lower: float | None = None
    empty: bool = False
    certificate: dict | None = None
    leaves: int = 0

    def __post_init__(self):
        if self.lower is not None and (math.isnan(self.lower) or self.lower == -math.inf):
            self.lower = None


@dataclass
class ProofResult:
    """The decision of a claim ``goal <= bound``: PROVED, REFUTED or UNKNOWN (see PROOF_STATUSES).

    counterexample: REFUTED: a region point (variable name -> value) where the goal exceeds the bound.
    reason: UNKNOWN: why no decision was reached.
    certificate: PROVED: the leaf certificate, or None.
    leaves: the leaf boxes behind the answer: the certificate's, else the boxes the search processed.
    """

    status: Status
    counterexample: dict[str, float] | None = None
    reason: str | None = None
    certificate: dict | None = None
    leaves: int = 0

    def __post_init__(self):
        self.status = Status(self.status)
        if self.status not in PROOF_STATUSES:
            raise ValueError(f"a proof is PROVED, REFUTED or UNKNOWN, not {self.status} "
                             "(report a solver's other answers as UNKNOWN with a reason)")


@runtime_checkable
class Verifier(Protocol):
    """What the pipeline uses of a verifier (module docstring). ``isinstance`` checks that every
    member is present, not their signatures."""

    name: str
    parallel: int

    def start(self) -> None: ...

    def close(self) -> None: ...

    def sup(self, ob, tol: float) -> SupResult: ...

    def sup_many(self, obs: Sequence, tol: float) -> list[SupResult]: ...

    def prove(self, ob, max_boxes: int | None = None) -> ProofResult: ...

    def prove_many(self, obs: Sequence, max_boxes: int | None = None) -> list[ProofResult]: ...


class SerialVerifier:
    """The rest of the contract for a verifier that decides one obligation at a time in this
    process: a subclass defines ``name``, ``sup`` and ``prove``."""

    parallel = 1

    def start(self) -> None:
        pass

    def close(self) -> None:
        pass

    def sup_many(self, obs: Sequence, tol: float) -> list[SupResult]:
        return [self.sup(ob, tol) for ob in obs]

    def prove_many(self, obs: Sequence, max_boxes: int | None = None) -> list[ProofResult]:
        return [self.prove(ob, max_boxes) for ob in obs]


@runtime_checkable
class Executor(Protocol):
    """Where the built-in verifier's independent calls run (``executors.DaskExecutor``): each
    result is what ``cvnl_lang.verify.builtin.sup`` / ``prove`` gives for the same arguments in
    this process, in the order of ``obs``."""

    def sup_many(self, obs: Sequence, tol: float, options=None) -> list: ...

    def prove_many(self, obs: Sequence, options=None) -> list: ...


def require_verifier(verifier) -> None:
    """TypeError unless ``verifier`` has every member of the contract, naming the missing ones."""
    if not isinstance(verifier, Verifier):
        # only to name what is missing in the message: the check itself is the isinstance above
        missing = [m for m in ("name", "parallel", "start", "close", "sup", "sup_many", "prove", "prove_many")
                   if not hasattr(verifier, m)]
        raise TypeError(f"{type(verifier).__name__} is not a Verifier (cvnl_lang.verify.contract): it lacks "
                        f"{', '.join(missing)}; a verifier deciding one obligation at a time can inherit "
                        "the rest from SerialVerifier")
