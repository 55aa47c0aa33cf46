"""One SMT-LIB file per obligation: the negation of "for all x in box ∩ region: goal <= bound" (unsat = proved).

``obligation_to_smt(ob, dialect)`` returns the text; ``emit_obligations`` writes ``out_dir/<dialect>/<id>.smt2``
atomically. Output is byte-identical for the same obligation (sorted arguments, exact numerals, no timestamps);
``with_source=False`` drops the source location from the header for golden tests.
"""
from __future__ import annotations

from cvnl_lang.fsutil import atomic_write_text

from fractions import Fraction
from pathlib import Path
from typing import Iterable

from cvnl_lang.compiler.backends.smtlib.dialects import DIALECTS, dialect as get_dialect
from cvnl_lang.compiler.backends.smtlib.neural import neural_macros
from cvnl_lang.compiler.backends.smtlib.numerals import precision_literal, real_literal, terminating_decimal
from cvnl_lang.compiler.backends.smtlib.printer import Printer, symbol_name
from cvnl_lang.compiler.obligation import Obligation

UNINTERPRETED_HEADER = "; uninterpreted: "


def _decimal_text(v) -> str | None:
    """An exact decimal for header display ("1/10000" -> "0.0001"); other text unchanged."""
    if v is None:
        return None
    try:
        q = Fraction(str(v))
    except (ValueError, ZeroDivisionError):
        return str(v)
    dec = terminating_decimal(abs(q))
    return str(v) if dec is None else ("-" if q < 0 else "") + dec


def _header(ob: Obligation, dialect_name: str, uninterpreted: list[str], with_source: bool) -> list[str]:
    from cvnl_lang import __version__

    src = str(ob.origin) if (with_source and ob.origin is not None) else "-"
    eps = _decimal_text(ob.meta.get("eps"))
    lines = [f"; cvnl obligation {ob.id}",
             f"; kind: {ob.kind}",
             f"; source: {src}",
             f"; compiler: cvnlc {__version__}",
             f"; delta: {_decimal_text(ob.meta.get('delta')) or '-'}",
             f"; epsilon: {eps if eps is not None else '-'}",
             f"; dialect: {dialect_name}",
             "; claim: for all variables in the box satisfying the region, goal <= bound",
             "; this file asserts the negation: unsat = proved"]
    if uninterpreted:
        lines.append(UNINTERPRETED_HEADER + " ".join(uninterpreted)
                     + "  (declared, not defined: sat on this file is inconclusive)")
    return lines


def obligation_to_smt(ob: Obligation, dialect_name: str, *, with_source: bool = True) -> str:
    if ob.is_query:
        raise ValueError(f"{ob.id} is an optimisation query (no bound): fix its bound with with_bound() first")
    d = get_dialect(dialect_name)
    pr = Printer(d, ob.functions)
    missing = [v for v in ob.variables if v not in ob.box]
    if missing:
        raise ValueError(f"{ob.id}: unbounded variables {missing}")
    body: list[str] = []
    for name in sorted(ob.functions):
        body.extend(neural_macros(ob.functions[name], pr))
    asserts: list[str] = []
    for v in ob.variables:
        lo, hi = ob.box[v]
        s = symbol_name(v.name)
        asserts.append(f"(assert (<= {real_literal(Fraction(lo))} {s}))")
        asserts.append(f"(assert (<= {s} {real_literal(Fraction(hi))}))")
    for c in ob.region:
        t = pr.term(c.expr)
        if c.lo is not None:
            asserts.append(f"(assert (<= {real_literal(Fraction(c.lo))} {t}))")
        if c.hi is not None:
            asserts.append(f"(assert (<= {t} {real_literal(Fraction(c.hi))}))")
    asserts.append(f"(assert (> {pr.term(ob.goal)} {real_literal(Fraction(ob.bound))}))")

    used = sorted(pr.used)
    uninterpreted = [f for f in used if f in d.uninterpreted]
    out = _header(ob, d.name, uninterpreted, with_source)
    out.append(f"(set-logic {d.logic})")
    if d.set_precision:
        out.append(f"(set-option :precision {precision_literal(str(ob.meta.get('delta', '1e-4')))})")
    if d.produce_models:
        out.append("(set-option :produce-models true)")
    out.extend(f"(declare-fun {symbol_name(v.name)} () Real)" for v in ob.variables)
    out.extend(f"(declare-fun {f} (Real) Real)" for f in uninterpreted)
    out.extend(d.defined[f][1] for f in used if f in d.defined)
    out.extend(body)
    out.extend(asserts)
    out.append("(check-sat)")
    out.append("(exit)")
    return "\n".join(out) + "\n"


def write_atomic(path: Path, text: str) -> None:
    atomic_write_text(path, text)


def emit_obligations(obligations: Iterable[Obligation], out_dir, dialects=DIALECTS, *,
                     with_source: bool = True) -> list[Path]:
    """Write ``out_dir/<dialect>/<id>.smt2`` for every (bound) obligation and dialect; returns the paths."""
    out_dir = Path(out_dir)
    paths: list[Path] = []
    obs = list(obligations)
    ids = [o.id for o in obs]
    if len(set(ids)) != len(ids):
        raise ValueError("duplicate obligation ids: " + ", ".join(sorted({i for i in ids if ids.count(i) > 1})))
    for dname in dialects:
        get_dialect(dname)
        for ob in obs:
            p = out_dir / dname / f"{ob.id}.smt2"
            write_atomic(p, obligation_to_smt(ob, dname, with_source=with_source))
            paths.append(p)
    return paths
