"""Answers of a solver run on one obligation file (its negation: unsat = proved).

PROVED: the negation is unsatisfiable. REFUTED: a genuine counterexample (``point``, state name -> value text;
``exact`` False when a value is a decimal approximation of an exact algebraic model value). DELTA_SAT: a
delta-complete solver found a box where the delta-weakened negation holds: only a *candidate* counterexample, never
a proof or a refutation. UNKNOWN, TIMEOUT, ERROR: no conclusion. The kinds are ``contract.Status``
members (equal to their names as plain strings).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from cvnl_lang.verify.contract import Status

PROVED, REFUTED, DELTA_SAT, UNKNOWN, TIMEOUT, ERROR = (Status.PROVED, Status.REFUTED, Status.DELTA_SAT, Status.UNKNOWN,
                                                       Status.TIMEOUT, Status.ERROR)
ANSWER_KINDS = (PROVED, REFUTED, DELTA_SAT, UNKNOWN, TIMEOUT, ERROR)


@dataclass
class Answer:
    kind: Status
    point: dict[str, str] = field(default_factory=dict)              # REFUTED: a model
    box: dict[str, tuple[str, str]] = field(default_factory=dict)    # DELTA_SAT: the candidate box
    message: str = ""
    exact: bool = True
    seconds: float | None = None

    def __post_init__(self):
        if self.kind not in ANSWER_KINDS:
            raise ValueError(f"unknown answer kind {self.kind}")
        self.kind = Status(self.kind)

    @property
    def proved(self) -> bool:
        return self.kind == PROVED

    def summary(self) -> str:
        if self.kind == REFUTED and self.point:
            approx = "" if self.exact else " (approx.)"
            return "REFUTED at " + ", ".join(f"{k} = {v}" for k, v in self.point.items()) + approx
        if self.kind == DELTA_SAT and self.box:
            return "DELTA_SAT (candidate) in " + ", ".join(f"{k} in [{a}, {b}]" for k, (a, b) in self.box.items())
        return self.kind + (f": {self.message}" if self.message else "")
