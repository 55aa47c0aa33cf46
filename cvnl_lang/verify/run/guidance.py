"""What held a step back, and which settings would help: each suggestion is checked before it is shown.

A suggestion is made only when the alternative was actually run and changed the outcome:

* Step 1 failed: Step 1 is run again (with Step 0's quadratic certificates it needs) with the Q
  the model did not choose (Q dropped, i.e. P chosen for the network, when the model gives Q; Q =
  identity when it gives none), and with the gain forms the model's ``local_gains`` left out. A
  setting is suggested when that Step 1 certifies.
* The run certified no more than Step 1's set (reach failed), or a negligible set: the same
  alternatives of Step 1 are run, and one is suggested when its certified local set is larger
  than the region this run claims (its measure, report/measure.py, is given).

Every alternative asks a verifier of its own ledger (sharing the answer cache, so taking the
suggestion re-decides nothing); nothing here changes the run's result or its certificate. The
checks cost one Step 0 and one Step 1 each; ``timings["guidance"]`` records them.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from fractions import Fraction


@dataclass
class Suggestion:
    setting: str                 # what to write in the model
    checked: str                 # what was run, and what it gave
    certifies: bool              # the alternative's Step 1 certified
    local_measure: float | None = None

    def to_json(self) -> dict:
        return {"setting": self.setting, "checked": self.checked, "certifies": self.certifies,
                "local_measure": self.local_measure}


@dataclass
class Guidance:
    step: str                                   # the step that failed or held the run back
    held_back: list[str] = field(default_factory=list)
    suggestions: list[Suggestion] = field(default_factory=list)
    not_shown: list[str] = field(default_factory=list)   # alternatives checked that would not help
    wall_s: float = 0.0

    def to_json(self) -> dict:
        return {"step": self.step, "held_back": self.held_back,
                "suggestions": [s.to_json() for s in self.suggestions], "checked_without_effect": self.not_shown,
                "wall_s": round(self.wall_s, 3)}

    def lines(self) -> list[str]:
        """The console's and the report's text."""
        out = [f"held back ({self.step}): {h}" for h in self.held_back]
        out += [f"suggestion (checked): {s.setting} — {s.checked}" for s in self.suggestions]
        if not self.suggestions and self.not_shown:
            out.append("no setting checked here changes the outcome (" + "; ".join(self.not_shown) + ")")
        return out


# ------------------------------------------------------------------ what held a step back
def local_held_back(record, names: list[str]) -> list[str]:
    """The rows of Step 1's last comparison matrix Λ that fail, with by how much: (Λc)_i must be < 0
    at the largest p allowed (p = c); a row at or above 0 is what held the step back."""
    det = (record.detail or {}) if record is not None else {}
    lam, c = det.get("last_lambda"), det.get("last_c") or {}
    if not lam:
        return [f"no scale of the local levels gave Λp < 0 ({det.get('gain_form', '?')} gain bounds)"]
    rows = det.get("last_names") or names
    form = det.get("gain_form", "paper")
    out = []
    for i, n in enumerate(rows):
        own = Fraction(lam[i][i])
        at_c = sum((Fraction(lam[i][j]) * Fraction(c.get(rows[j], 1)) for j in range(len(rows))), Fraction(0))
        if own >= 0:
            out.append(f"{n}: Λ_{n}{n} = {float(own):.4g} >= 0 ({form} gains): the couplings into {n} outweigh its "
                       "own decay at every level")
        elif at_c >= 0:
            inflow = at_c - own * Fraction(c.get(n, 1))
            out.append(f"{n}: row {n} of Λp < 0 fails at p = c by {float(at_c):.4g} ({form} gains: coupling "
                       f"terms {float(inflow):.4g} against own decay {float(-own * Fraction(c.get(n, 1))):.4g})")
    return out or [f"Λ ({form} gains) has no p > 0 with Λp < 0 although every row holds at p = c"]


def reach_held_back(records) -> list[str]:
    """Which subsystem's reach inequality stopped the reach chains, at which start scale, and by how much."""
    out = []
    for rec in records:
        if rec is None or rec.ok:
            continue
        for attempt in (rec.detail or {}).get("failed_chains", [])[-2:]:
            at = attempt.get("failed_at")
            where = f"subsystem {at}" if at else "the chain as a whole"
            out.append(f"{rec.name}: at start scale {attempt['scale']:.4g} of the isolated levels, {where}: "
                       f"{attempt['reason']}")
    return out


# ------------------------------------------------------------------ the checks
def _without_q(ir):
    """The model with every quadratic candidate's Q removed: P_i chosen for the network."""
    lyap = tuple(replace(ly, settings={k: v for k, v in ly.settings.items() if k != "Q"})
                 if ly.kind == "quadratic" else ly for ly in ir.lyapunov)
    return replace(ir, lyapunov=lyap)


def _with_identity_q(ir):
    lyap = tuple(replace(ly, settings={**ly.settings, "Q": "identity"}) if ly.kind == "quadratic" else ly
                 for ly in ir.lyapunov)
    if not any(ly.kind == "quadratic" for ly in lyap):
        from cvnl_lang.compiler.ir import LyapunovIR
        lyap = lyap + (LyapunovIR("quadratic", tuple(s.name for s in ir.subsystems), {"Q": "identity"}),)
    return replace(ir, lyapunov=lyap)


def _model_gives_q(ir) -> bool:
    return any(ly.kind == "quadratic" and "Q" in ly.settings for ly in ir.lyapunov)


def _local_with(ctx, ir, form: str | None, cache_dir):
    """Step 0 (quadratic) and Step 1 of ``ir`` (gain form ``form``, None: the model's), on a ledger
    of their own; (record, context) or (None, reason) when the alternative cannot run."""
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.diagnostics import ModelError
    from cvnl_lang.verify.answers.ledger import Ledger
    from cvnl_lang.verify.run import engine
    from cvnl_lang.verify.run.candidates import build_candidates

    try:
        der = derive(ir) if ir is not ctx.ir else ctx.der
    except ModelError as e:
        return None, f"the model does not derive ({e})"
    cands = {"quadratic": build_candidates(ir, der)["quadratic"]} if ir is not ctx.ir else \
        {"quadratic": ctx.candidates["quadratic"]}
    ledger = Ledger(ctx.ledger.verifier, tol=ctx.ledger.tol, cache_dir=cache_dir)
    alt = engine.Context(ir, der, cands, ledger, eps=ctx.eps, margin=ctx.margin)
    iso = engine.step0(alt, ["quadratic"])["quadratic"]
    bad = [n for n, lv in iso.items() if not lv.ok]
    if bad:
        return None, "no isolated quadratic certificate for " + ", ".join(bad)
    return engine.step1(alt, iso, None, form), alt


def _alternatives(ctx):
    """(setting text, model, gain form) of every cheap alternative to what this run used."""
    ir = ctx.ir
    form = ir.strategy.options.get("local_gains")
    out = []
    if _model_gives_q(ir):
        out.append(("drop `Q` from `lyapunov quadratic { ... }` (P_i chosen for the network)", _without_q(ir), None))
    else:
        out.append(("`lyapunov quadratic { Q = identity }`", _with_identity_q(ir), None))
    if form in ("paper", "weighted"):  # `both` (the default) already tries both forms
        other = "weighted" if form == "paper" else "paper"
        out.append((f"`local_gains = both` (or `{other}`) in the verify block", ir, other))
    return out


def _measure(alt_ctx, levels) -> float:
    from cvnl_lang.report.measure import measure_table
    return sum(m.value for m in measure_table(alt_ctx, "quadratic", levels).values())


def after_local_failure(ctx, record, cache_dir=None) -> Guidance:
    """Step 1 failed: what held it back, and the alternatives whose Step 1 certifies."""
    t0 = time.perf_counter()
    names = [s.name for s in ctx.ir.subsystems]
    g = Guidance("Step 1 (local stability)", local_held_back(record, names))
    for setting, ir, form in _alternatives(ctx):
        rec, alt = _local_with(ctx, ir, form, cache_dir)
        if rec is None:
            g.not_shown.append(f"{setting}: {alt}")
        elif rec.ok:
            measure = _measure(alt, rec.levels)
            g.suggestions.append(Suggestion(setting, f"Step 1 with it certifies (scale {_scale(rec)}, local "
                                                     f"set of measure {measure:.4g})", True, measure))
        else:
            g.not_shown.append(f"{setting}: Step 1 fails as well")
    g.wall_s = time.perf_counter() - t0
    return g


def after_small_region(ctx, region_measure: float, why: str, reach_records, cache_dir=None) -> Guidance:
    """The run certified only Step 1's set, or a negligible one (``why``): what held the reach step
    back, and the alternatives whose certified local set is larger than this run's region."""
    t0 = time.perf_counter()
    g = Guidance(why, reach_held_back(reach_records))
    for setting, ir, form in _alternatives(ctx):
        rec, alt = _local_with(ctx, ir, form, cache_dir)
        if rec is None:
            g.not_shown.append(f"{setting}: {alt}")
            continue
        if not rec.ok:
            g.not_shown.append(f"{setting}: its Step 1 fails")
            continue
        measure = _measure(alt, rec.levels)
        if measure > region_measure:
            g.suggestions.append(Suggestion(setting, f"its Step 1 alone certifies a set of measure {measure:.4g}, "
                                                     f"more than this run's {region_measure:.4g}", True, measure))
        else:
            g.not_shown.append(f"{setting}: its Step 1 certifies measure {measure:.4g}, not more than "
                               f"{region_measure:.4g}")
    g.wall_s = time.perf_counter() - t0
    return g


def _scale(rec) -> str:
    return "reused" if rec.scale is None else f"{float(rec.scale):.4g}"


# ------------------------------------------------------------------ why Q = identity
def identity_fallback_reasons(ctx) -> list[str]:
    """For the subsystems whose model gives no Q but whose P solves the plain equation with Q = I:
    why the network's choice (compiler/passes/network_p.py) came back to Q = identity."""
    fallen = [n for n, d in ctx.der.subsystems.items() if getattr(d, "choice", "") == "Q = identity (no Q in the model)"]
    if not fallen:
        return []
    try:
        scores = _fraction_scores(ctx)
    except Exception as e:  # noqa: BLE001 - an explanation must not stop a run
        scores, error = {}, f"{type(e).__name__}: {e}"
    else:
        error = None
    who = ", ".join(fallen)
    if scores and min(scores, key=lambda f: (scores[f], f)) == 0.0:
        listed = ", ".join(f"f = {f:g}: {v:.4g}" for f, v in sorted(scores.items()))
        return [f"no Q in the model for {who}: the network's choice of P (shift f of each subsystem's decay rate, "
                f"scored by the rightmost eigenvalue of Step 1's weighted comparison matrix at the origin) picked "
                f"f = 0, which is Q = identity: it scored best ({listed}; more negative is better)"]
    if error is not None or not scores:
        return [f"no Q in the model for {who}: the network's choice of P could not be scored"
                f"{f' ({error})' if error else ''}, so Q = identity is used"]
    return [f"no Q in the model for {who}: the shifted Lyapunov equation gave no P for the chosen shift, so "
            "Q = identity is used"]


def _fraction_scores(ctx) -> dict[float, float]:
    import numpy as np

    from cvnl_lang.compiler.passes.network_p import choose_fraction
    A = {n: d.A for n, d in ctx.der.subsystems.items()}
    sizes = {n: len(d.symbols) for n, d in ctx.der.subsystems.items()}
    DG0 = {p: np.array(cd.DG.subs({v: 0 for v in cd.variables}).tolist(), dtype=float)
           for p, cd in ctx.der.couplings.items()}
    return choose_fraction(A, DG0, sizes)[1]
