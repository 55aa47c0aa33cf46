"""Refute the network when its linearisation is provably unstable, else explain why Step 1 failed.

``refute_if_unstable`` runs before any step: one exact Jacobian and one float eigenvalue and, only
when that eigenvalue lies right of the axis, the ball-arithmetic proof; a network it cannot refute
goes on to the steps unchanged. ``diagnose_local_failure`` runs after a Step 1 failure:

* Re λ > 0 proved (enclose.py) for an eigenvalue λ of A_net: by Lyapunov's indirect method the
  origin is unstable, so the result is "refuted".
* Re λ > 0 in floating point only: "unknown"; the float value is reported, nothing is claimed.
* A stable linearisation: "unknown"; the rows of Step 1's comparison matrix Λ that fail are listed
  (the gain bounds, not the network, are what failed), with what to try instead.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from cvnl_lang.verify.stability.enclose import MAX_STATES, enclose_eigenvalue
from cvnl_lang.verify.stability.linearise import mode_shares, network_jacobian
from cvnl_lang.verify.stability.record import refutation_record
from cvnl_lang.verify.stability.smooth import not_smooth_at_origin
from cvnl_lang.verify.stability.spectrum import rightmost_eigenpair

NOT_STABLE = "the origin is not asymptotically stable; no region of attraction exists"
# a subsystem carries the mode when it holds more than this share of the eigenvector's squared norm
MODE_SHARE = 0.10
MODE_TOP = 3            # else the largest few shares are named
ROWS_SHOWN = 5
# |Re λ| below this, relative to the matrix's largest entry, counts as on the imaginary axis
MARGINAL_TOL = 1e-9


@dataclass
class Diagnosis:
    result: str                                   # "refuted" | "unknown"
    notes: list[str] = field(default_factory=list)
    data: dict = field(default_factory=dict)      # certificate.json's "linearisation"
    wall_s: float = 0.0


def diagnose_local_failure(der, names: list[str], local_record) -> Diagnosis:
    """The run's result and notes after Step 1 (``local_record``, its failed StepRecord) failed."""
    t0 = time.perf_counter()
    detail = (local_record.detail or {}) if local_record is not None else {}
    try:
        diagnosis = _diagnose(der, names, detail)
    except Exception as e:  # the diagnosis explains an unknown result: it must not turn it into a crash
        diagnosis = Diagnosis("unknown", [f"the linearisation diagnosis failed ({type(e).__name__}: {e})",
                                          *_lambda_notes(detail, names)], {"evaluated": False})
    diagnosis.wall_s = time.perf_counter() - t0
    diagnosis.data["wall_s"] = round(diagnosis.wall_s, 3)
    return diagnosis


def refute_if_unstable(der, names: list[str]) -> Diagnosis | None:
    """Before any step: a refuted Diagnosis when A_net provably has an eigenvalue with Re > 0;
    None otherwise (the steps then run as they would have)."""
    t0 = time.perf_counter()
    try:
        jac = network_jacobian(der, names)
        if jac is None or not jac.exact or jac.size > MAX_STATES:
            return None
        t = time.perf_counter()
        pair = rightmost_eigenpair(jac.matrix)
        if pair is None or pair.value.real <= MARGINAL_TOL * _scale(jac):
            return None
        diagnosis = _from_eigenpair(der, names, {}, jac, pair, time.perf_counter() - t)
    except Exception:  # noqa: BLE001 - a quick test ahead of the steps must never stop a run
        return None
    if diagnosis.result != "refuted":
        return None
    diagnosis.wall_s = time.perf_counter() - t0
    diagnosis.data.update({"stage": "before the steps", "wall_s": round(diagnosis.wall_s, 3)})
    return diagnosis


def _scale(jac) -> float:
    return max(1.0, float(abs(jac.matrix).max())) if jac.matrix.nnz else 1.0


def _diagnose(der, names, detail: dict) -> Diagnosis:
    jac = network_jacobian(der, names)
    if jac is None:
        return Diagnosis("unknown", ["the linearised network could not be evaluated at the origin",
                                     *_lambda_notes(detail, names)], {"evaluated": False})
    t = time.perf_counter()
    pair = rightmost_eigenpair(jac.matrix)
    return _from_eigenpair(der, names, detail, jac, pair, time.perf_counter() - t)


def _from_eigenpair(der, names, detail: dict, jac, pair, eig_s: float) -> Diagnosis:
    data = {"evaluated": True, "states": jac.size, "exact": jac.exact, "eigen_s": round(eig_s, 3)}
    if pair is None:
        return Diagnosis("unknown", ["the rightmost eigenvalue of the linearised network was not found "
                                     f"({jac.size} states)", *_lambda_notes(detail, names)], data)
    value = pair.value
    shares = mode_shares(jac, pair.vector)
    carriers = _carriers(shares)
    data.update({"rightmost": {"real": value.real, "imag": value.imag, "method": pair.method},
                 "mode": {n: round(shares[n], 6) for n in carriers}})
    scale = _scale(jac)
    if value.real > 0:
        t = time.perf_counter()
        rough = _not_smooth(der, names)
        if rough is not None:
            enclosure, why = None, f"the vector field is not smooth near the origin ({rough}), so the " \
                                   "linearisation decides nothing"
        elif jac.exact:
            enclosure, why = enclose_eigenvalue(jac.entries, jac.size, value, pair.vector)
        else:
            enclosure, why = None, "the linearisation has irrational entries"
        data["proof_s"] = round(time.perf_counter() - t, 3)
        if enclosure is not None:
            data["enclosure"] = enclosure.to_json()
        if enclosure is not None and enclosure.proves_unstable:
            data["proved_unstable"] = True
            data["refutation"] = refutation_record(_state_names(der, names), jac.entries, enclosure, value)
            return Diagnosis("refuted", [_refutation(enclosure, shares, carriers)], data)
        data["proved_unstable"] = False
        if enclosure is not None:
            why = f"the proved enclosure Re λ ∈ {enclosure.real.str(6, radius=True)} does not exclude 0"
        return Diagnosis("unknown", [
            f"the linearised network looks unstable: rightmost eigenvalue ≈ {_complex_text(value)} "
            f"(floating point, not proved: {why}); mode in {_shares_text(shares, carriers)}",
            *_lambda_notes(detail, names)], data)
    data["proved_unstable"] = False
    if value.real > -MARGINAL_TOL * scale:
        head = (f"the linearised network is on the stability boundary: rightmost eigenvalue ≈ "
                f"{_complex_text(value)} (floating point), so the linearisation decides nothing, and "
                "Step 1 needs exponential stability")
    else:
        head = (f"the linearised network is stable (rightmost eigenvalue ≈ {_complex_text(value)}, "
                "floating point), so Step 1's gain bounds, not the network, failed")
    # what to change is said by run/guidance.py, which checks each suggestion before it is shown
    return Diagnosis("unknown", [head, *_lambda_notes(detail, names)], data)


def _not_smooth(der, names: list[str]) -> str | None:
    exprs = [e for n in names for e in der.subsystems[n].f]
    exprs += [e for c in der.couplings.values() for e in c.G]
    return not_smooth_at_origin(exprs, [s for n in names for s in der.subsystems[n].symbols])


def _state_names(der, names: list[str]) -> list[str]:
    return [s.name for n in names for s in der.subsystems[n].symbols]


def _refutation(enclosure, shares: dict, carriers: list[str]) -> str:
    imag = enclosure.imag
    where = ("" if imag.is_exact() and imag == 0
             else f", Im λ ∈ {imag.str(10, radius=True)}")
    approx = complex(float(enclosure.real.mid()), float(imag.mid()))
    return (f"refuted: the linearised network has an eigenvalue λ ≈ {_complex_text(approx)} with "
            f"Re λ ∈ {enclosure.real.str(10, radius=True)} > 0{where} (proved in ball arithmetic: "
            f"{enclosure.method}); the unstable mode lives in {_shares_text(shares, carriers)}; {NOT_STABLE}")


def _carriers(shares: dict[str, float]) -> list[str]:
    ranked = sorted(shares, key=lambda n: -round(shares[n], 9))   # ties keep the model's order
    large = [n for n in ranked if shares[n] > MODE_SHARE]
    return large if large else ranked[:MODE_TOP]


def _shares_text(shares: dict, carriers: list[str]) -> str:
    return ", ".join(f"{n} ({100 * shares[n]:.0f}%)" for n in carriers)


def _complex_text(value: complex) -> str:
    if value.imag == 0:
        return f"{value.real:.6g}"
    return f"{value.real:.6g} {'+' if value.imag > 0 else '-'} {abs(value.imag):.6g}i"


def _lambda_notes(detail: dict, names: list[str]) -> list[str]:
    """Which rows of the last Λ tried fail, and why no p exists (from Step 1's failure record)."""
    lam = detail.get("last_lambda")
    if not lam:
        return []
    row_names = detail.get("last_names") or names
    c = detail.get("last_c") or {}
    levels = [Fraction(c[n]) if n in c else Fraction(1) for n in row_names]
    size = len(row_names)
    own = [i for i in range(size) if lam[i][i] >= 0]
    if own:
        rows, why = own, "Λ_ii >= 0: the coupling gains into it outweigh its own decay, whatever p"
    else:
        at_c = [sum((lam[i][j] * levels[j] for j in range(size)), Fraction(0)) for i in range(size)]
        rows, why = [i for i in range(size) if at_c[i] >= 0], "(Λc)_i >= 0 at p = c, the largest p allowed"
    form = detail.get("gain_form")
    head = f"rows of Λ that fail{f' ({form} gain bounds)' if form else ''}"
    notes = []
    if rows:
        shown = ", ".join(row_names[i] for i in rows[:ROWS_SHOWN])
        more = f" and {len(rows) - ROWS_SHOWN} more" if len(rows) > ROWS_SHOWN else ""
        notes.append(f"{head}: {shown}{more} ({why})")
    abscissa = _abscissa(lam)
    if abscissa is not None and abscissa >= 0:
        notes.append(f"Λ's rightmost eigenvalue ≈ {abscissa:.4g} >= 0, so no p > 0 has Λp < 0")
    return notes


def _abscissa(lam) -> float | None:
    try:
        return float(np.max(np.linalg.eigvals(np.array([[float(v) for v in row] for row in lam])).real))
    except (np.linalg.LinAlgError, ValueError):
        return None
