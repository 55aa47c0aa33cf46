"""SOS candidates for the subsystems of a model that declare `lyapunov sos { ... }`.

The bridge between the compiler (SystemIR + Derivation: f, symbols, P per subsystem) and the
expanding-interior synthesis. Identical subsystems (same dynamics up to renaming, same P, box
and settings; vdp10 has two pairs) are synthesised once and the result renamed.
The results are candidates: feed ``result.polynomial_terms()`` to
``cvnl_lang.compiler.passes.candidates.polynomial_candidate`` and verify them like any other.
"""
from __future__ import annotations

import dataclasses
from fractions import Fraction

import sympy as sp

from cvnl_lang.diagnostics import Diagnostic, ModelError
from cvnl_lang.sos.numpoly import BAD_SOS_INPUT
from cvnl_lang.sos.result import SOSResult

SETTINGS = {"degree": int, "multiplier_degree": int, "iterations": int, "shape": str,
            "box_margin": float, "decrease_margin": float}


def sos_options(settings: dict, span=None) -> dict:
    """Keyword arguments for sos_lyapunov from a `lyapunov sos` block's settings."""
    out, bad = {}, []
    for key, value in settings.items():
        kind = SETTINGS.get(key)
        if kind is None:
            bad.append(Diagnostic(BAD_SOS_INPUT, f"unknown `lyapunov sos` setting `{key}`", span,
                                  hint="known settings: " + ", ".join(SETTINGS)))
            continue
        try:
            if kind is int:
                if isinstance(value, bool) or int(value) != value:
                    raise ValueError
                out[key] = int(value)
            elif kind is float:
                out[key] = float(Fraction(str(value)))
            else:
                if not isinstance(value, str):
                    raise ValueError
                out[key] = value
        except (TypeError, ValueError, ZeroDivisionError):
            bad.append(Diagnostic(BAD_SOS_INPUT, f"`{key}` must be {kind.__name__}, not {value!r}",
                                  span))
    if bad:
        raise ModelError(bad)
    return out


def _cache_path(cache_dir, key: tuple):
    import hashlib
    from pathlib import Path
    return Path(cache_dir) / f"sos-{hashlib.sha256(repr(key).encode()).hexdigest()[:24]}.json"


def _load_cached(cache_dir, key: tuple, symbols) -> SOSResult | None:
    """An SDP result stored by an earlier run with the same identity key (dynamics, P, box,
    options). It is a numerical candidate like a fresh one: the verifier re-checks it either way."""
    import json
    if cache_dir is None:
        return None
    try:
        d = json.loads(_cache_path(cache_dir, key).read_text())
        if d.get("key") != repr(key):
            return None
        terms = [(Fraction(c), tuple(int(e) for e in m)) for c, m in d["terms"]]
        return SOSResult(tuple(symbols), terms, float(d["claimed_level"]), 0.0, d.get("history", []),
                         d.get("shape_level"), int(d["degree"]), int(d["multiplier_degree"]), d.get("solver", ""))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _store(cache_dir, key: tuple, r: SOSResult) -> None:
    import json
    from cvnl_lang.fsutil import atomic_write_text
    if cache_dir is None:
        return
    atomic_write_text(_cache_path(cache_dir, key), json.dumps({
        "key": repr(key), "terms": [[str(c), list(m)] for c, m in r.terms], "claimed_level": r.claimed_level,
        "time_s": r.time_s, "history": r.history, "shape_level": r.shape_level, "degree": r.degree,
        "multiplier_degree": r.multiplier_degree, "solver": r.solver}, default=str))


def sos_candidates(ir, der, progress: bool = False, cache_dir=None) -> dict[str, SOSResult]:
    """Subsystem name -> SOSResult for every subsystem covered by a `lyapunov sos` block.
    ``cache_dir``: SDP results are stored there by identity and reused by later runs."""
    from cvnl_lang.sos.expanding_interior import sos_lyapunov

    done: dict[tuple, SOSResult] = {}
    out: dict[str, SOSResult] = {}
    for sub in ir.subsystems:
        spec = ir.lyapunov_for(sub.name, "sos")
        if spec is None:
            continue
        d = der.subsystems[sub.name]
        options = sos_options(spec.settings, spec.span)
        box = [(Fraction(s.lo), Fraction(s.hi)) for s in sub.states]
        key = _identity_key(d.f, d.symbols, d.P, box, options)
        if key in done:
            out[sub.name] = dataclasses.replace(done[key], variables=tuple(d.symbols),
                                                time_s=0.0)
            continue
        result = _load_cached(cache_dir, key, d.symbols)
        if result is None:
            result = sos_lyapunov(d.f, list(d.symbols), d.P, box=box, progress=progress,
                                  span=spec.span, **options)
            _store(cache_dir, key, result)
        done[key] = out[sub.name] = result
    return out


def _identity_key(f, symbols, P, box, options) -> tuple:
    """Dynamics with the states renamed to placeholders, so equal subsystems compare equal."""
    placeholders = sp.symbols(f"_sos_x0:{len(symbols)}", real=True)
    renamed = tuple(sp.srepr(sp.expand(fk.xreplace(dict(zip(symbols, placeholders)))))
                    for fk in f)
    return (renamed, tuple(sp.srepr(e) for e in P), tuple(box), tuple(sorted(options.items())))


def polynomial_candidates(ir, der, progress: bool = False, cache_dir=None) -> tuple[dict, dict[str, SOSResult]]:
    """({subsystem: Candidate of kind "polynomial"}, {subsystem: SOSResult}) for the pipeline:
    ``candidates["polynomial"] = polynomial_candidates(ir, der)[0]`` before running the steps
    (the strategy maps reach(sos) to the polynomial candidates)."""
    from cvnl_lang.compiler.passes.candidates import polynomial_candidate

    results = sos_candidates(ir, der, progress, cache_dir)
    return ({n: polynomial_candidate(der, n, r.polynomial_terms()) for n, r in results.items()},
            results)
