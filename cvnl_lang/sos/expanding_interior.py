"""Expanding-interior SOS synthesis of a Lyapunov function for one polynomial subsystem.

Starting from V0 = xᵀPx, alternate the γ-step, the β-step and the V-step (see steps.py) for a
few iterations, keeping the V with the largest β (the shape level, the method's objective).

Numerics: the SDP runs in scaled coordinates y = x / s (s = the box half-widths), so that a
degree-10 identity on a box such as [-2.5,2.5]x[-5.5,5.5] does not mix coefficients of wildly
different size; the result is mapped back to x. Finally V is rescaled so that the trace of its
quadratic part equals trace(P) (V's level stays comparable with the quadratic xᵀPx levels),
and its coefficients are rounded to exact decimals. Every level here is the SDP's *claim*;
cvnl's verifier re-checks the rounded polynomial soundly.
"""
from __future__ import annotations

import time
from fractions import Fraction

import numpy as np
import sympy as sp

from cvnl_lang.diagnostics import Diagnostic, ModelError, Span
from cvnl_lang.sos import numpoly as npl
from cvnl_lang.sos.numpoly import BAD_SOS_INPUT, NumPoly
from cvnl_lang.sos.result import SOSResult, rounded_terms
from cvnl_lang.sos.sdp import solver_options
from cvnl_lang.sos.steps import Problem, beta_step, gamma_step, v_step


def sos_lyapunov(f: sp.Matrix, x: list[sp.Symbol], P: sp.Matrix, degree: int = 6,
                 multiplier_degree: int = 4, iterations: int = 15, box=None,
                 progress: bool = False, shape: str = "P", rel_tol: float = 1e-3,
                 stall_tol: float = 1e-3, box_margin: float = 0.0, decrease_margin: float = 1e-6,
                 span: Span | None = None) -> SOSResult:
    """SOS Lyapunov candidate for ẋ = f(x) by the expanding-interior method.

    ``box``: optional [(lo, hi), ...] per state with lo < 0 < hi; the γ-step then also
    certifies {V ≤ γ} ⊂ box. ``shape``: "P" (p = xᵀPx) or "identity" (p = xᵀx).
    ``box_margin``: certify containment in the box shrunk by this fraction (0.01 keeps the set
    1% away from the walls, so a sound re-check need not back off for the box).
    ``decrease_margin``: ε in ∇V·f <= -ε|y|² and V >= ε|y|² (y = x / box half-widths).
    ``span``: where diagnostics point (e.g. the `lyapunov sos` block).
    Raises ModelError E340 for non-polynomial dynamics, E341 for unusable P, box or origin."""
    started = time.perf_counter()
    x = list(x)
    n = len(x)
    field_exact = npl.polynomial_field(f, x, span)
    p_matrix = _check_inputs(field_exact, x, P, box, shape, degree, multiplier_degree, span,
                             box_margin, decrease_margin)
    scales = (np.array([max(abs(float(lo)), abs(float(hi))) for lo, hi in box])
              if box is not None else np.ones(n))

    # ẏ_k = f_k(S y) / s_k; polynomials of V and p: q(S y)
    field = [npl.scale(npl.substitute_scaling(npl.to_float(fk), scales), 1.0 / scales[k])
             for k, fk in enumerate(field_exact)]
    v0 = npl.substitute_scaling(npl.quadratic_form(p_matrix), scales)
    shape_x = npl.quadratic_form(p_matrix if shape == "P" else np.eye(n))
    box_polys = []
    for k, (lo, hi) in enumerate(box or []):
        lo_y, hi_y = ((1.0 - box_margin) * float(lo) / scales[k],
                      (1.0 - box_margin) * float(hi) / scales[k])
        unit = tuple(int(i == k) for i in range(n))
        square = tuple(2 * int(i == k) for i in range(n))
        zero = (0,) * n
        box_polys.append({square: -1.0, unit: lo_y + hi_y, zero: -lo_y * hi_y})
    problem = Problem(n=n, field=field, shape=npl.substitute_scaling(shape_x, scales),
                      box=box_polys, degree=degree, multiplier_degree=multiplier_degree,
                      eps=decrease_margin)

    history: list[dict] = []
    best = None  # (beta, gamma, V)
    v, gamma_guess, beta_guess = v0, 1.0, 1.0
    with _Progress(progress, iterations) as bar:
        for it in range(iterations + 1):
            t0 = time.perf_counter()
            gamma, mult = gamma_step(problem, v, rel_tol, start=gamma_guess)
            if gamma is None:
                history.append({"iteration": it, "status": "gamma-step infeasible"})
                break
            beta, contain = beta_step(problem, v, gamma, rel_tol, start=beta_guess)
            if beta is None:
                history.append({"iteration": it, "gamma": gamma, "status": "beta-step infeasible"})
                break
            mult.s1 = contain.s1
            # "gamma" is in the solver's scaling; "level" is the same claim for the normalised V
            history.append({"iteration": it, "gamma": gamma, "beta": beta,
                            "level": gamma * _normalised(v, scales, p_matrix)[1],
                            "seconds": round(time.perf_counter() - t0, 3)})
            bar.update(it, gamma, beta)
            improved = best is None or beta > best[0] * (1 + stall_tol)
            if best is None or beta > best[0]:
                best = (beta, gamma, v)
            if it == iterations or (it > 0 and not improved):
                break
            _, new_v = v_step(problem, gamma, mult)
            if new_v is None:
                history[-1]["status"] = "V-step failed"
                break
            v, gamma_guess, beta_guess = new_v, gamma, beta

    solver = solver_options()["solver"]
    if best is None:
        # no level at all: report V0 at level 0 (an empty claim, certainly not a proof)
        return SOSResult(tuple(x), rounded_terms(npl.quadratic_form(p_matrix)), 0.0,
                         time.perf_counter() - started, history, None, degree,
                         multiplier_degree, solver)
    beta, gamma, v = best
    v_x, factor = _normalised(v, scales, p_matrix)
    return SOSResult(tuple(x), rounded_terms(v_x), gamma * factor,
                     time.perf_counter() - started, history, beta, degree,
                     multiplier_degree, solver)


def _normalised(v: NumPoly, scales: np.ndarray, p_matrix: np.ndarray) -> tuple[NumPoly, float]:
    """V back in x, scaled so that its quadratic part has trace(P); returns (V, factor)."""
    n = len(scales)
    v_x = npl.substitute_scaling(v, 1.0 / scales)
    trace = sum(v_x.get(tuple(2 * int(i == k) for i in range(n)), 0.0) for k in range(n))
    factor = float(np.trace(p_matrix)) / trace
    return npl.scale(v_x, factor), factor


def _check_inputs(field_exact, x, P, box, shape, degree, multiplier_degree, span,
                  box_margin=0.0, decrease_margin=1e-6) -> np.ndarray:
    n = len(x)
    bad = []
    zero = (0,) * n
    for k, fk in enumerate(field_exact):
        if fk.get(zero, Fraction(0)) != 0:
            bad.append(Diagnostic(BAD_SOS_INPUT, f"the origin is not an equilibrium: "
                                  f"d{x[k]}/dt = {fk[zero]} at 0", span))
    try:
        p_matrix = np.array([[float(P[i, j]) for j in range(n)] for i in range(n)])
    except (TypeError, IndexError, ValueError):
        raise ModelError([Diagnostic(BAD_SOS_INPUT, f"P must be a numeric {n}x{n} matrix",
                                     span)]) from None
    if not np.allclose(p_matrix, p_matrix.T) or np.linalg.eigvalsh(
            0.5 * (p_matrix + p_matrix.T)).min() <= 0:
        bad.append(Diagnostic(BAD_SOS_INPUT, "P must be symmetric positive definite", span))
    if box is not None:
        try:
            usable = len(box) == n and all(float(lo) < 0 < float(hi) for lo, hi in box)
        except (TypeError, ValueError):
            usable = False
        if not usable:
            bad.append(Diagnostic(BAD_SOS_INPUT, "the box must give (lo, hi) with lo < 0 < hi "
                                  "for every state", span))
    if not (0.0 <= box_margin < 1.0 and decrease_margin > 0.0):
        bad.append(Diagnostic(BAD_SOS_INPUT, "need 0 <= box_margin < 1 and decrease_margin > 0",
                              span))
    if shape not in ("P", "identity"):
        bad.append(Diagnostic(BAD_SOS_INPUT, f"unknown shape {shape!r} (use 'P' or 'identity')",
                              span))
    if degree < 2 or degree % 2 or multiplier_degree < 0 or multiplier_degree % 2:
        bad.append(Diagnostic(BAD_SOS_INPUT, "degree must be even and >= 2, multiplier_degree "
                              "even and >= 0", span,
                              hint="the paper uses degree = 6, multiplier_degree = 4"))
    if bad:
        raise ModelError(bad)
    return p_matrix


class _Progress:
    """A rich progress line on stderr, or nothing."""

    def __init__(self, enabled: bool, iterations: int):
        self.enabled, self.iterations = enabled, iterations

    def __enter__(self):
        if self.enabled:
            from rich.console import Console
            from rich.progress import Progress
            self._progress = Progress(console=Console(stderr=True), transient=True)
            self._progress.start()
            self._task = self._progress.add_task("SOS expanding interior",
                                                 total=self.iterations + 1)
        return self

    def update(self, it: int, gamma: float, beta: float) -> None:
        if self.enabled:
            self._progress.update(self._task, completed=it + 1, description=(
                f"SOS iteration {it}/{self.iterations}: γ={gamma:.4g} β={beta:.4g}"))

    def __exit__(self, *exc):
        if self.enabled:
            self._progress.stop()
        return False
