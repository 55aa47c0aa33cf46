"""The `cvnlc` command line: subcommands live in `cvnl_lang/commands/<name>.py`.

Each command module defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.
Modules are imported only when their subcommand runs, so `cvnlc check` does not pay for torch.
Exceptions map to exit codes here, and nothing reaches the user as a traceback. SIGTERM and SIGINT
stop the command's child processes and unwind it (``cvnl_lang.interrupt``); a command module may
define ``resume_hint(args) -> str``, printed after "interrupted:".
"""
from __future__ import annotations

import argparse
import importlib.util
import importlib
import sys

from cvnl_lang.exit_codes import EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_MODEL, EXIT_OK

# subcommand -> (module, one-line help). Order is the order shown in --help.
COMMANDS = {
    "check": ("cvnl_lang.commands.check", "check a .net model and report diagnostics"),
    "fmt": ("cvnl_lang.commands.fmt", "print the canonical form of a .net file"),
    "compile": ("cvnl_lang.commands.compile", "lower a model to IR, derivations, SMT-LIB files and training scripts"),
    "train": ("cvnl_lang.commands.train", "train neural Lyapunov functions (Zubov PDE)"),
    "verify": ("cvnl_lang.commands.verify", "run the verification steps and write a certificate"),
    "run": ("cvnl_lang.commands.run", "compile, train and verify in one go"),
    "recheck": ("cvnl_lang.commands.recheck", "re-check a certificate independently (arb ball arithmetic)"),
    "emit-smt": ("cvnl_lang.commands.emit_smt", "write the SMT-LIB files of a finished verification"),
    "check-smt": ("cvnl_lang.commands.check_smt", "run an external SMT solver on emitted files"),
    "simulate": ("cvnl_lang.commands.simulate", "simulate the network from inside and outside the certified set"),
    "generate": ("cvnl_lang.commands.generate", "write a generated network model (random Van der Pol or power network)"),
}

EPILOG = """exit codes:
  0   ok (checked / certified)
  1   refuted (a counterexample was found)
  2   unknown or timed out
  3   model error (diagnostics printed)
  4   missing tool (dReal, z3, cvc5 ...)
  70  internal error (a bug in cvnlc: please report it)
  130 interrupted (Ctrl-C, SIGINT); 143: terminated (SIGTERM). Run the same command again to resume
"""


def _available_commands() -> dict:
    out = {}
    for name, (module, help_text) in COMMANDS.items():
        if importlib.util.find_spec(module) is not None:
            out[name] = (module, help_text)
    return out


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    parser = argparse.ArgumentParser(
        prog="cvnlc", description="cvnl compiler: certify regions of attraction of interconnected systems",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    available = _available_commands()
    for name, (module, help_text) in available.items():
        p = sub.add_parser(name, help=help_text, description=help_text, epilog=EPILOG,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        p.set_defaults(_module=module)
    return parser, available


def main(argv: list[str] | None = None) -> int:
    import importlib.util  # noqa: F401  (find_spec above)

    argv = list(sys.argv[1:] if argv is None else argv)
    parser, available = build_parser()
    # Let each subcommand add its own arguments: import only the one being run.
    if argv and argv[0] in available:
        mod = importlib.import_module(available[argv[0]][0])
        sub_parser = parser._subparsers._group_actions[0].choices[argv[0]]  # noqa: SLF001
        mod.add_arguments(sub_parser)
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: 0 for --help, 2 for usage errors -> model error code
        code = e.code if isinstance(e.code, int) else 1
        return EXIT_OK if code == 0 else EXIT_MODEL
    if args.version:
        from cvnl_lang import __version__
        print(f"cvnlc {__version__}")
        return EXIT_OK
    if not getattr(args, "command", None):
        parser.print_help()
        return EXIT_MODEL
    from cvnl_lang.diagnostics import ModelError, ToolMissing
    from cvnl_lang.interrupt import Interrupted, handle_interrupts
    mod = importlib.import_module(args._module)
    try:
        with handle_interrupts():
            return int(mod.run(args))
    except (ModelError, ToolMissing) as e:
        for d in e.diagnostics:
            print(d.render(), file=sys.stderr)
        n = sum(1 for d in e.diagnostics if d.severity == "error")
        if n:
            print(f"{n} error{'s' if n != 1 else ''}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt as e:  # SIGINT or SIGTERM (Interrupted), or a Ctrl-C outside the handler
        print(_interrupted_message(mod, args), file=sys.stderr, flush=True)
        return e.exit_code if isinstance(e, Interrupted) else EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    except Exception as e:  # a bug in cvnlc: short message, no traceback unless asked for
        import os
        import traceback
        if os.environ.get("CVNL_TRACEBACK"):
            traceback.print_exc()
        print(f"cvnlc: internal error: {type(e).__name__}: {e} (set CVNL_TRACEBACK=1 for details)",
              file=sys.stderr)
        return EXIT_INTERNAL


def _interrupted_message(mod, args) -> str:
    """"interrupted", and what is kept for a resume where the command says (``resume_hint(args)``)."""
    hint = getattr(mod, "resume_hint", None)
    return f"interrupted: {hint(args)}" if hint is not None else "interrupted"


if __name__ == "__main__":
    sys.exit(main())
