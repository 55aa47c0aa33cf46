"""cvnlc check-smt DIR [--solver z3|cvc5|dreal] [--timeout S]: run an external solver on emitted .smt2 files.

Files are those under DIR in a folder named after the solver's dialect (``DIR/<dialect>/*.smt2``, at any depth,
as ``cvnlc compile`` and ``cvnlc emit-smt`` write them), else the .smt2 files directly in DIR. Prints one row per
file (id, answer, seconds). Exit 0 if every file is PROVED, 1 if any is REFUTED, 2 otherwise; 4 if the solver is
missing. DELTA_SAT (dReal) is a candidate counterexample only: it counts as "not proved", never as refuted.
"""
from __future__ import annotations

import json
from pathlib import Path

HELP = "run an external SMT solver on emitted files"
E_SOLVER_MISSING = "E401"
E_NO_FILES = "E402"


def add_arguments(parser) -> None:
    parser.add_argument("dir", metavar="DIR", help="folder with emitted .smt2 files")
    parser.add_argument("--solver", choices=("dreal", "z3", "cvc5"), default=None,
                        help="solver to run (default: the first available of dreal, z3, cvc5)")
    parser.add_argument("--timeout", type=float, default=60.0, metavar="S", help="seconds per file (default 60)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")


def find_files(root: Path, dialect: str) -> list[Path]:
    files = sorted(p for p in root.rglob("*.smt2") if p.parent.name == dialect)
    if not files:
        files = sorted(root.glob("*.smt2"))
    return files


def _missing(runner):
    from cvnl_lang.diagnostics import Diagnostic, ToolMissing
    return ToolMissing(Diagnostic(E_SOLVER_MISSING, f"the solver {runner.name} is not available",
                                  None, hint=runner.how_to_install))


def run(args) -> int:
    from cvnl_lang.diagnostics import Diagnostic, ModelError
    from cvnl_lang.verify.runners import PROVED, REFUTED, all_runners, get_runner

    root = Path(args.dir)
    if not root.is_dir():
        raise ModelError([Diagnostic(E_NO_FILES, f"{root} is not a directory", None)])
    if args.solver:
        runner = get_runner(args.solver)
        if not runner.available():
            raise _missing(runner)
    else:
        avail = [r for r in all_runners() if r.available()]
        if not avail:
            raise _missing(all_runners()[0])
        runner = next((r for r in avail if find_files(root, r.dialect)), avail[0])
    files = find_files(root, runner.dialect)
    if not files:
        raise ModelError([Diagnostic(E_NO_FILES, f"no .smt2 files for {runner.dialect} under {root}", None,
                                     hint="write them with `cvnlc compile FILE -o DIR --levels LEVELS.json`")])
    rows = []
    for f in files:
        ans = runner.run(f, args.timeout)
        rel = f.relative_to(root)
        rows.append({"id": f.stem, "file": str(rel), "answer": ans.kind, "seconds": round(ans.seconds or 0.0, 3),
                     "detail": ans.summary() if ans.kind != PROVED else ""})
    if args.json:
        print(json.dumps({"solver": runner.name, "version": runner.version(), "results": rows}, indent=2))
    else:
        w = max(len(r["file"]) for r in rows)
        print(f"{'id'.ljust(w)}  {'answer':<9}  {'time (s)':>8}")
        for r in rows:
            line = f"{r['file'].ljust(w)}  {r['answer']:<9}  {r['seconds']:>8.3f}"
            if r["detail"]:
                line += f"  {r['detail']}"
            print(line)
        n_ok = sum(r["answer"] == PROVED for r in rows)
        print(f"{runner.name} {runner.version()}: {n_ok}/{len(rows)} proved")
    if all(r["answer"] == PROVED for r in rows):
        return 0
    if any(r["answer"] == REFUTED for r in rows):
        return 1
    return 2
