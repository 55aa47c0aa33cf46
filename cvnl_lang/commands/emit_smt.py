"""cvnlc emit-smt RUN_DIR [-o OUT] [--no-source]: the SMT-LIB files of a finished verification.

Reads ``RUN_DIR/ir.json`` (the compiled model), ``RUN_DIR/bounds.json`` (every constant the verification
certified: the record documented in ``cvnl_lang.compiler.backends.smtlib.levels``) and, for neural stages,
``RUN_DIR/weights/<S>.npz`` (arrays W0, b0, W1, b1, ... with W of shape (out, in), the last layer linear with one
output). Writes ``OUT/<stage>/<dialect>/<id>.smt2`` (OUT defaults to RUN_DIR/smt/paper): the paper's
inequalities at the certified constants. They are implied by the decided statements a run writes itself
(``RUN_DIR/smt/<dialect>/``, listed in ``RUN_DIR/smt/manifest.json``), which relax sources to boxes.
"""
from __future__ import annotations

import json
from pathlib import Path

HELP = "write the SMT-LIB files of a finished verification"
E_RUN_DIR = "E403"


def add_arguments(parser) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR", help="folder of a finished `cvnlc verify` run")
    parser.add_argument("-o", "--output", default=None, help="output folder (default RUN_DIR/smt/paper)")
    parser.add_argument("--no-source", action="store_true", help="leave source locations out of the headers")


def load_neural(der, weights_dir: Path) -> dict:
    import numpy as np

    from cvnl_lang.compiler.passes.candidates import neural_candidate

    out = {}
    for name in der.subsystems:
        p = weights_dir / f"{name}.npz"
        if not p.is_file():
            continue
        with np.load(p) as z:
            layers, k = [], 0
            while f"W{k}" in z:
                layers.append((z[f"W{k}"], z[f"b{k}"]))
                k += 1
        out[name] = neural_candidate(der, name, layers)
    return out


def run(args) -> int:
    from cvnl_lang.compiler.backends.smtlib.levels import emit_for_run
    from cvnl_lang.compiler.ir import SystemIR
    from cvnl_lang.compiler.passes.derive import derive
    from cvnl_lang.diagnostics import Diagnostic, ModelError

    run_dir = Path(args.run_dir)
    need = [run_dir / "ir.json", run_dir / "bounds.json"]
    missing = [str(p) for p in need if not p.is_file()]
    if missing:
        raise ModelError([Diagnostic(E_RUN_DIR, f"not a finished verification run: missing {', '.join(missing)}",
                                     None, hint="run `cvnlc verify` first")])
    try:
        ir = SystemIR.loads(need[0].read_text(encoding="utf-8"))
        record = json.loads(need[1].read_text(encoding="utf-8"))
    except (ValueError, KeyError, TypeError) as e:
        raise ModelError([Diagnostic(E_RUN_DIR, f"cannot read the run in {run_dir}: {e}", None)]) from None
    der = derive(ir)
    neural = load_neural(der, run_dir / "weights")
    out = Path(args.output) if args.output else run_dir / "smt" / "paper"
    try:
        paths = emit_for_run(ir, der, record, out, neural=neural, with_source=not args.no_source)
    except (KeyError, ValueError) as e:
        raise ModelError([Diagnostic(E_RUN_DIR, f"incomplete verification record: {e}", None)]) from None
    print(f"wrote {len(paths)} files under {out}")
    return 0
