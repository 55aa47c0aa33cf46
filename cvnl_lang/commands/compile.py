"""`cvnlc compile FILE -o DIR [--levels LEVELS.json]`: lower the model and write DIR/ir.json.

The pipeline is: load the model -> write ir.json -> the further emit steps in
``further_outputs`` (derivations, SMT-LIB files, training scripts: added by later passes).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

HELP = "lower a model to IR, derivations, SMT-LIB files and training scripts"


def add_arguments(parser) -> None:
    parser.add_argument("file", help="the .net model")
    parser.add_argument("-o", "--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--levels", metavar="LEVELS.json", default=None,
                        help="fixed levels to check instead of searching (LEVELS.json shape)")
    parser.add_argument("--no-amortise", action="store_true",
                        help="train every instance of a template from scratch (default: instances after the "
                             "first fine-tune from a trained neighbour)")


def load_levels(path: str, system) -> dict:
    """Read and validate a LEVELS.json file against the model (E307)."""
    from cvnl_lang.diagnostics import Diagnostic, ModelError
    from cvnl_lang.semantics.strategy import validate_levels

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"), parse_float=str, parse_int=str)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ModelError([Diagnostic("E307", f"cannot read levels file {path}: {e}")]) from None
    names = [s.name for s in system.subsystems]
    kinds = {n: {ly.kind for ly in system.lyapunov if n in ly.subsystems} for n in names}
    problems: list[str] = []
    levels = validate_levels(data, names, kinds, problems)
    if problems:
        raise ModelError([Diagnostic("E307", f"levels file {path}: {p}") for p in problems])
    return levels


def further_outputs(ir, out_dir: Path, args) -> None:
    """The emit steps after ir.json: DIR/derivation.json (exact A, Q, P, Jacobians), DIR/casadi/*.casadi
    (the vector fields, couplings and their Jacobians as casadi Functions), the SMT-LIB files of every
    obligation whose constants are known (``--levels`` or levels fixed in the model), and one
    standalone training script per distinct subsystem with a neural candidate."""
    from cvnl_lang.compiler.backends.smtlib.levels import compile_outputs
    from cvnl_lang.compiler.passes.casadi_functions import write_casadi_functions
    from cvnl_lang.compiler.passes.derive import derive

    der = derive(ir)
    compile_outputs(ir, out_dir, getattr(args, "levels_data", None), der=der)
    write_casadi_functions(ir, der, Path(out_dir) / "casadi")
    if any(ly.kind == "neural" for ly in ir.lyapunov):
        from cvnl_lang.compiler.backends.training.emit import emit_training_scripts
        jobs = emit_training_scripts(ir, out_dir, amortised=not getattr(args, "no_amortise", False))
        print(f"wrote {len(jobs)} training script(s) under {out_dir / 'train'}", file=sys.stderr)


def write_outputs(ir, out_dir: Path, args) -> None:
    """ir.json and every further output of `cvnlc compile` (used by `cvnlc run` too)."""
    from cvnl_lang.commands.fmt import write_atomically

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_atomically(out_dir / "ir.json", ir.dumps())
    further_outputs(ir, out_dir, args)


def run(args) -> int:
    import dataclasses

    from cvnl_lang.semantics import load_model

    system = load_model(args.file)
    args.levels_data = load_levels(args.levels, system) if args.levels else None
    if args.levels_data is not None:
        system = dataclasses.replace(system, strategy=dataclasses.replace(system.strategy,
                                                                          levels=args.levels_data))
    out_dir = Path(args.out)
    write_outputs(system, out_dir, args)
    print(f"wrote {out_dir / 'ir.json'}", file=sys.stderr)
    return 0
