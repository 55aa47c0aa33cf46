"""SMT-LIB files of the decided statements, and ``smt/manifest.json``.

Every answer in certificate.json gets one file per dialect, printed from the very obligation the
verifier decided (the compiler's builder, after its named relaxations), with the certified
constant fixed:

* a query answered BOUNDED (a certified upper bound u of sup goal over region ∩ box): the statement
  "for all x in box ∩ region: goal <= u";
* a query answered EMPTY: "region ∩ box is empty", written as "for all x in box ∩ region: 1 <= 0";
* a proof answered PROVED: the obligation itself.

A query's certified lower bound (a point where the goal is at least that value) is an existence
claim, checked by ``cvnlc recheck`` at its point, not a file here. Each file asserts the negation
(unsat = the statement holds). The manifest maps each answer (its id and its content digest, since
one id recurs across reach iterations) to its files, paths relative to the run directory, says why
a dialect has no file (a term it cannot print, an undecided answer), and notes where a file declares a
function the dialect lacks (unsat still holds for every interpretation of it; sat is inconclusive).
"""
from __future__ import annotations

import json
from dataclasses import replace
from fractions import Fraction
from pathlib import Path

import sympy as sp

from cvnl_lang.compiler.backends.smtlib.dialects import DIALECTS
from cvnl_lang.compiler.backends.smtlib.emit import UNINTERPRETED_HEADER, obligation_to_smt
from cvnl_lang.compiler.backends.smtlib.printer import UnsupportedTerm
from cvnl_lang.fsutil import atomic_write_text
from cvnl_lang.verify.contract import Answer
from cvnl_lang.verify.outputs.certificate import answer_key

MANIFEST_FORMAT = "cvnl.smt-manifest/1"


def decided_statement(entry):
    """(statement obligation, its claim in words), or (None, why there is none)."""
    ob = entry.obligation
    if ob is None:
        return None, "the answer carries no obligation"
    answer = entry.answer
    if entry.query:
        if answer == Answer.BOUNDED:
            return ob.with_bound(Fraction(entry.bound)), "goal <= certified upper bound"
        if answer == Answer.EMPTY:
            return replace(ob, goal=sp.Integer(1), bound=Fraction(0)), "the region is empty"
        return None, f"undecided ({answer})"
    if answer == Answer.PROVED:
        return ob, "goal <= bound"
    return None, f"not proved ({answer})"


def _uninterpreted(text: str) -> list[str]:
    for line in text.splitlines():
        if line.startswith(UNINTERPRETED_HEADER):
            return line[len(UNINTERPRETED_HEADER):].split("  (")[0].split()
        if not line.startswith(";"):
            return []
    return []


def write_answer_files(entries, run_dir, dialects=DIALECTS) -> dict:
    """Write ``smt/<dialect>/<id>.<digest>.smt2`` for every entry and ``smt/manifest.json``;
    returns the manifest."""
    run_dir = Path(run_dir)
    rows, seen = [], set()
    for e in entries:
        key = answer_key(e) if e.obligation is not None else None
        row = {"id": e.id, "key": key, "kind": e.kind, "answer": str(e.answer), "files": {}, "reasons": {}}
        statement, claim = decided_statement(e)
        row["claim"] = claim
        if statement is None:
            row["reasons"] = {d: claim for d in dialects}
            rows.append(row)
            continue
        for d in dialects:
            rel = f"smt/{d}/{e.id}.{key[:12]}.smt2"
            try:
                text = obligation_to_smt(statement, d)
            except (UnsupportedTerm, RecursionError) as exc:
                row["reasons"][d] = f"not expressible in {d}: {exc}" if isinstance(exc, UnsupportedTerm) \
                    else "the expression is too deep to print"
                continue
            if rel not in seen:  # the same answer used by two steps is one file
                atomic_write_text(run_dir / rel, text)
                seen.add(rel)
            row["files"][d] = rel
            declared = _uninterpreted(text)
            if declared:
                row.setdefault("notes", {})[d] = (f"declared, not defined: {', '.join(declared)} (unsat holds for "
                                                  "every interpretation; sat is inconclusive)")
        rows.append(row)
    manifest = {"format": MANIFEST_FORMAT, "obligations": rows}
    atomic_write_text(run_dir / "smt" / "manifest.json", json.dumps(manifest, indent=1) + "\n")
    return manifest
