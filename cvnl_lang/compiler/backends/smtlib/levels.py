"""Bound obligations from known constants: ``--levels LEVELS.json`` of ``cvnlc compile`` and ``cvnlc emit-smt``.

LEVELS.json (``emit_for_levels``) maps a subsystem name to its levels::

    {"S1": {"quadratic": {"local": 0.2243, "roa": [0.2243, 1.9588]}, "neural": {"roa": [0.19, 0.79]}}}

giving, per subsystem: ``local.<S>`` (isolated form 2||P Dg||_F <= lambda_min(Q) - margin on P(local)),
``quad_roa.<S>`` and ``box.<S>.*`` for the quadratic band, and ``neural_roa.<S>``, ``box.<S>.*``,
``nonempty.<S>`` for the neural band when a trained candidate is supplied. The margin is the model's
``strategy.margin``; the (box) gap too.

A finished verification (``emit_for_run``) is a record of every constant it certified::

    {"eps": "1e-4",                                     # optional, default strategy.margin
     "isolated": {...LEVELS.json shape...},              # optional: the isolated certificates
     "local": {"levels": {"S1": c1, ...}, "r": {"S1": r11, "S1.S9": r19, ...}},
                                                        # weighted gains: "form": "weighted", "r" holds rho_i
                                                        # and b_ij, "r_own" a_ij (local_weighted.py)
     "quadratic": [{"c": {...}, "v": {...}, "gains": {"S1.S9": g19, ...}}, ...],    # reach steps, in order
                                                        # (a step with "route": "direct" certified its inner
                                                        #  levels by ineq3 alone: no ineq5 files for it)
     "neural_incl": {"S1": [c1_V, c2_P], ...},
     "neural": [{"c": {...}, "v": {...}, "gains": {...}}, ...]}

written as ``out_dir/<stage>/<dialect>/<id>.smt2`` with stages ``isolated``, ``local``, ``quadratic_1``, ..., ``neural_incl``,
``neural_1``, ...; a reach step gives ``gain.<T>.<S>`` (ineq4), ``reach.<S>`` (ineq5) and ``reach_direct.<S>``
(ineq3) for every subsystem, plus ``box``/``nonempty`` at its outer level v.
"""
from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import Mapping

from cvnl_lang.compiler.backends.smtlib.dialects import DIALECTS
from cvnl_lang.compiler.backends.smtlib.emit import emit_obligations
from cvnl_lang.compiler.ir import SystemIR
from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.compiler.passes import obligations as O
from cvnl_lang.compiler.passes.candidates import Candidate, quadratic_candidate
from cvnl_lang.diagnostics import DiagnosticBag

E_LEVELS = "E360"


def _num(v, what: str, bag: DiagnosticBag, span) -> Fraction | None:
    try:
        q = O.exact(v)
    except (TypeError, ValueError, ZeroDivisionError):
        bag.error(E_LEVELS, f"{what}: {v!r} is not a number", span)
        return None
    if q <= 0:
        bag.error(E_LEVELS, f"{what}: level {v!r} must be positive", span)
        return None
    return q


def _band(v, what, bag, span):
    if not (isinstance(v, (list, tuple)) and len(v) == 2):
        bag.error(E_LEVELS, f"{what}: expected [c1, c2]", span)
        return None
    a, b = _num(v[0], what, bag, span), _num(v[1], what, bag, span)
    if a is None or b is None:
        return None
    if a > b:
        bag.error(E_LEVELS, f"{what}: c1 = {v[0]} exceeds c2 = {v[1]}", span)
        return None
    return a, b


def obligations_for_levels(ir: SystemIR, der, levels: Mapping, neural: Mapping[str, Candidate] | None = None
                           ) -> tuple[list[Obligation], list[str]]:
    """The bound obligations of LEVELS.json, and notes on what was skipped (e.g. neural levels without weights).
    Raises ModelError(E360) for unknown subsystems or malformed levels."""
    neural = dict(neural or {})
    bag = DiagnosticBag()
    span = ir.strategy.span
    names = [s.name for s in ir.subsystems]
    if not isinstance(levels, Mapping):
        bag.error(E_LEVELS, "levels must map subsystem names to their levels", span)
        bag.raise_if_errors()
    for k in levels:
        if k not in names:
            bag.error(E_LEVELS, f"levels name an unknown subsystem {k!r}", span,
                      hint="subsystem names as `cvnlc check --json` prints them: " + ", ".join(names))
    bag.raise_if_errors()
    margin = ir.strategy.margin
    obs: list[Obligation] = []
    skipped: list[str] = []
    for name in names:  # model order: deterministic file list
        entry = levels.get(name)
        if entry is None:
            continue
        if not isinstance(entry, Mapping):
            bag.error(E_LEVELS, f"levels of {name} must be an object", span)
            continue
        for key in entry:
            if key not in ("quadratic", "neural"):
                bag.error(E_LEVELS, f"levels of {name}: unknown candidate kind {key!r} (quadratic, neural)", span)
        quad = entry.get("quadratic") or {}
        q = quadratic_candidate(der, name)
        outer = None  # the largest quadratic level: its box faces keep every smaller sublevel set inside too
        if "local" in quad:
            c = _num(quad["local"], f"{name}.quadratic.local", bag, span)
            if c is not None:
                obs.append(O.local_isolated(ir, der, name, c, margin))
                outer = c
        if "roa" in quad:
            band = _band(quad["roa"], f"{name}.quadratic.roa", bag, span)
            if band is not None:
                obs.append(O.roa(ir, der, q, band[0], band[1], margin))
                outer = band[1] if outer is None else max(outer, band[1])
        if outer is not None:
            obs.extend(O.box(ir, der, q, outer))
        nent = entry.get("neural") or {}
        if "roa" in nent:
            band = _band(nent["roa"], f"{name}.neural.roa", bag, span)
            if band is not None:
                cand = neural.get(name)
                if cand is None:
                    skipped.append(f"neural_roa.{name}: no trained weights")
                else:
                    obs.append(O.roa(ir, der, cand, band[0], band[1], margin))
                    obs.extend(O.box(ir, der, cand, band[1]))
                    try:
                        obs.append(O.nonempty(ir, der, cand, band[0]))
                    except ValueError as e:
                        bag.error(E_LEVELS, f"{name}.neural.roa: {e}", span)
    bag.raise_if_errors()
    return obs, skipped


def emit_for_levels(ir: SystemIR, der, levels: Mapping, out_dir, *, neural: Mapping[str, Candidate] | None = None,
                    dialects=DIALECTS, with_source: bool = True) -> list[Path]:
    """``cvnlc compile --levels``: write ``out_dir/<dialect>/<id>.smt2`` for every obligation LEVELS fixes."""
    obs, _ = obligations_for_levels(ir, der, levels, neural)
    return emit_obligations(obs, out_dir, dialects, with_source=with_source)


# ---------------------------------------------------------------- a finished verification

def _reach_step(ir, der, cands: Mapping[str, Candidate], step: Mapping, eps) -> list[Obligation]:
    c, v, gains = step["c"], step["v"], step.get("gains", {})
    obs: list[Obligation] = []
    pairs = sorted(der.couplings)
    for (t, s) in pairs:
        key = f"{t}.{s}"
        obs.append(O.gain(ir, der, cands[t], cands[s], v[t], v[s], gains.get(key)))
    for sub in (x.name for x in ir.subsystems):
        srcs = [s for (t, s) in pairs if t == sub]
        gsum = None
        if all(f"{sub}.{s}" in gains for s in srcs):
            gsum = sum((O.exact(gains[f"{sub}.{s}"]) for s in srcs), Fraction(0))
        if step.get("route", "both") != "direct":  # "direct": inner levels came from ineq3 alone
            obs.append(O.reach(ir, der, cands[sub], c[sub], v[sub], gsum, eps))
        obs.append(O.reach_direct(ir, der, cands[sub], {s: cands[s] for s in srcs}, c[sub], v[sub],
                                  {s: v[s] for s in srcs}, eps))
        obs.extend(O.box(ir, der, cands[sub], v[sub]))
        if cands[sub].kind != "quadratic":
            obs.append(O.nonempty(ir, der, cands[sub], c[sub]))
    return [o for o in obs if not o.is_query]


def obligations_for_run(ir: SystemIR, der, record: Mapping, neural: Mapping[str, Candidate] | None = None
                        ) -> dict[str, list[Obligation]]:
    """Stage name -> bound obligations of a finished verification record (see the module docstring)."""
    eps = O.exact(record.get("eps", ir.strategy.margin))
    names = [s.name for s in ir.subsystems]
    quad = {n: quadratic_candidate(der, n) for n in names}
    stages: dict[str, list[Obligation]] = {}
    if record.get("isolated"):
        stages["isolated"] = obligations_for_levels(ir, der, record["isolated"], neural)[0]
    loc = record.get("local")
    if loc:
        lv, r = loc["levels"], loc.get("r", {})
        if loc.get("form") == "weighted":
            r_own = loc.get("r_own", {})
            obs = [O.local_weighted(ir, der, n, lv[n], r.get(n)) for n in names]
            obs += [O.local_weighted_gain(ir, der, t, s, which, lv[t], lv[s], gains.get(f"{t}.{s}"))
                    for (t, s) in sorted(der.couplings) for which, gains in (("own", r_own), ("other", r))]
        else:
            obs = [O.local(ir, der, n, lv[n], r.get(n)) for n in names]
            obs += [O.local_gain(ir, der, t, s, lv[t], lv[s], r.get(f"{t}.{s}")) for (t, s) in sorted(der.couplings)]
        for n in names:  # Prop. 1 needs all of P_i(c_i) where the dynamics were checked: inside the box
            obs += O.box(ir, der, quad[n], lv[n])
        stages["local"] = [o for o in obs if not o.is_query]
    for k, step in enumerate(record.get("quadratic", []), start=1):
        stages[f"quadratic_{k}"] = _reach_step(ir, der, quad, step, eps)
    incl = record.get("neural_incl")
    if incl:
        if not neural:
            raise ValueError("neural_incl needs the trained neural candidates")
        stages["neural_incl"] = [O.neural_incl(ir, der, neural[n], incl[n][0], incl[n][1]) for n in names if n in incl]
    for k, step in enumerate(record.get("neural", []), start=1):
        if not neural:
            raise ValueError("neural reach steps need the trained neural candidates")
        stages[f"neural_{k}"] = _reach_step(ir, der, neural, step, eps)
    return stages


def emit_for_run(ir: SystemIR, der, record: Mapping, out_dir, *, neural: Mapping[str, Candidate] | None = None,
                 dialects=DIALECTS, with_source: bool = True) -> list[Path]:
    """``cvnlc emit-smt``: write every bound obligation of a finished verification, one folder per stage."""
    paths: list[Path] = []
    for stage, obs in obligations_for_run(ir, der, record, neural).items():
        paths += emit_obligations(obs, Path(out_dir) / stage, dialects, with_source=with_source)
    return paths


def compile_outputs(ir: SystemIR, out_dir, levels: Mapping | None = None, *,
                    neural: Mapping[str, Candidate] | None = None, with_source: bool = True, der=None) -> list[Path]:
    """The part of ``cvnlc compile -o DIR [--levels L]`` owned by this back end: ``DIR/derivation.json`` (exact
    A, Q, P, Jacobians) and, when levels are known (``--levels`` or fixed in the model's strategy),
    ``DIR/smt/<dialect>/<id>.smt2``. Raises ModelError (not Hurwitz, bad levels). Returns the written paths."""
    from cvnl_lang.compiler.backends.smtlib.emit import write_atomic
    from cvnl_lang.compiler.passes.derive import derive

    out = Path(out_dir)
    der = der if der is not None else derive(ir)
    target = out / "derivation.json"
    write_atomic(target, der.dumps())
    paths = [target]
    levels = levels if levels is not None else ir.strategy.levels
    if levels:
        paths += emit_for_levels(ir, der, levels, out / "smt", neural=neural, with_source=with_source)
    return paths
