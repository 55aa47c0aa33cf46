"""SOSResult: the synthesised polynomial with exact decimal coefficients, and its JSON form."""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from decimal import Decimal
from fractions import Fraction
from pathlib import Path

import sympy as sp

from cvnl_lang.sos.numpoly import Monomial, NumPoly

SIGNIFICANT_DIGITS = 12


def exact_decimal(c: float, digits: int = SIGNIFICANT_DIGITS) -> Fraction:
    """c rounded to ``digits`` significant decimal digits, as an exact Fraction.

    Rounding is harmless for soundness: the verifier checks the rounded polynomial itself."""
    return Fraction(Decimal(f"{c:.{digits - 1}e}"))


def decimal_text(c: Fraction) -> str:
    """Exact decimal text of a Fraction whose denominator divides a power of ten."""
    d = Decimal(c.numerator) / Decimal(c.denominator)
    text = format(d.normalize(), "f")
    if Fraction(Decimal(text)) != c:
        return f"{c.numerator}/{c.denominator}"
    return text


@dataclass(frozen=True)
class SOSResult:
    """A candidate SOS Lyapunov function V and the level its SDP *claims* (not a proof)."""

    variables: tuple[sp.Symbol, ...]
    terms: list[tuple[Fraction, Monomial]]
    claimed_level: float
    time_s: float
    history: list[dict] = field(default_factory=list)
    shape_level: float | None = None    # β: {p <= β} ⊂ {V <= claimed_level}, also a claim
    degree: int = 6
    multiplier_degree: int = 4
    solver: str = ""

    @property
    def V(self) -> sp.Expr:
        total = sp.Integer(0)
        for c, m in self.terms:
            mono = sp.Integer(1)
            for xk, e in zip(self.variables, m):
                mono *= xk ** e
            total += sp.Rational(c.numerator, c.denominator) * mono
        return total

    def numeric(self) -> NumPoly:
        return {m: float(c) for c, m in self.terms}

    def polynomial_terms(self) -> list[list]:
        """[[exact coefficient text, [exponent per variable]], ...]: the certificate's
        "polynomial" terms and the input of compiler.passes.candidates.polynomial_candidate."""
        return [[decimal_text(c), list(m)] for c, m in self.terms]

    def to_json(self) -> dict:
        return {
            "variables": [str(x) for x in self.variables],
            "terms": self.polynomial_terms(),
            "claimed_level": self.claimed_level,
            "shape_level": self.shape_level,
            "time_s": round(self.time_s, 3),
            "degree": self.degree,
            "multiplier_degree": self.multiplier_degree,
            "solver": self.solver,
            "history": self.history,
        }

    def write_json(self, path: str | Path) -> None:
        """Atomic write: a temp file in the same directory, then os.replace."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump(self.to_json(), fh, indent=1)
                fh.write("\n")
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise


def rounded_terms(v: NumPoly, drop_below: float = 1e-11) -> list[tuple[Fraction, Monomial]]:
    """Exact decimal terms, graded order; coefficients negligible next to the largest dropped."""
    biggest = max((abs(c) for c in v.values()), default=0.0)
    out = []
    for m in sorted(v, key=lambda m: (sum(m), tuple(-e for e in m))):
        c = v[m]
        if abs(c) > drop_below * biggest:
            out.append((exact_decimal(c), m))
    return out
