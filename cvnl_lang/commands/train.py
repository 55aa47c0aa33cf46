"""`cvnlc train FILE|DIR`: train the neural Lyapunov candidates of a model (Zubov PDE)."""
from __future__ import annotations

import json
from pathlib import Path

from cvnl_lang.compiler.load import load_ir
from cvnl_lang.diagnostics import Diagnostic, ModelError

HELP = "train neural Lyapunov functions (Zubov PDE)"


def add_arguments(parser) -> None:
    parser.add_argument("model", metavar="FILE|DIR", help="a .net model, or a compiled directory holding ir.json")
    parser.add_argument("-o", "--out", metavar="OUT", help="output directory (default: DIR itself, or FILE's stem)")
    parser.add_argument("--jobs", type=int, default=2, help="training processes in parallel (default 2)")
    parser.add_argument("--preset", choices=["paper", "fast"], help="training preset (default: the model's, else fast)")
    parser.add_argument("--epochs", type=int, help="override the number of epochs (smoke runs)")
    parser.add_argument("--collocation", type=int, help="override the collocation points per epoch")
    parser.add_argument("--data", type=int, help="override the number of trajectory data points")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars or lines (progress lines: heartbeat every "
                             "CVNL_PROGRESS_INTERVAL seconds, default 30)")
    parser.add_argument("--no-amortise", action="store_true",
                        help="train every instance of a template from scratch (default: instances after the "
                             "first fine-tune from a trained neighbour)")
    parser.add_argument("--json", action="store_true", help="print {subsystem: weights path} as JSON")
    parser.add_argument("--scheduler", help="run the training scripts as tasks of a Dask cluster at this address "
                                            "(tcp://HOST:PORT; its workers must share this file system)")


def run(args) -> int:
    from cvnl_lang.train.runner import train_all
    for key in ("jobs", "epochs", "collocation", "data"):
        value = getattr(args, key)
        if value is not None and value <= 0:
            raise ModelError([Diagnostic("E311", f"--{key} must be positive, got {value}")])
    path = Path(args.model)
    ir = load_ir(path)
    out = _out_dir(args)
    overrides = {k: getattr(args, k) for k in ("epochs", "collocation", "data") if getattr(args, k) is not None}
    _note_ignored_settings(ir, args.preset, overrides)
    executor = None
    if args.scheduler:
        from cvnl_lang.verify.executors import DaskExecutor
        executor = DaskExecutor(args.scheduler)
    from cvnl_lang import progress
    try:
        # --no-progress: no bars, no progress lines, no heartbeat
        with progress.session(enabled=not args.no_progress):
            paths = train_all(ir, out, jobs=args.jobs, overrides=overrides or None, progress=not args.no_progress,
                              preset=args.preset, executor=executor, amortised=not args.no_amortise)
    finally:
        if executor is not None:
            executor.close()
    if args.json:
        print(json.dumps({k: str(v) for k, v in sorted(paths.items())}, indent=2))
    else:
        for sub, p in sorted(paths.items(), key=lambda kv: [int(t) if t.isdigit() else t for t in _split(kv[0])]):
            print(f"{sub}: {p}")
    return 0


def resume_hint(args) -> str:
    """Printed after "interrupted:" (a killed training job resumes from its last epoch checkpoint)."""
    return (f"trained weights and checkpoints are kept in {_out_dir(args) / 'weights'}; "
            "run the same command again to resume")


def _out_dir(args) -> Path:
    """-o OUT, else a compiled DIR itself, else the .net FILE's stem."""
    path = Path(args.model)
    return Path(args.out) if args.out else (path if path.is_dir() else path.with_suffix(""))


def _note_ignored_settings(ir, preset, overrides) -> None:
    """Say so when the fast preset sets aside the model's paper-style training budget."""
    import sys
    from cvnl_lang.compiler.backends.training.emit import plan_jobs
    ignored = sorted({k for _, _, _, settings in plan_jobs(ir, preset=preset, overrides=overrides or None)
                      for k in settings["ignored"]})
    if ignored:
        print(f"note: the fast training preset uses its own {', '.join(ignored)}; the model's values apply "
              "with --preset paper", file=sys.stderr)


def _split(name: str) -> list[str]:
    import re
    return re.findall(r"\d+|\D+", name)
