"""The one way a command gets a model's IR: a .net file through the language front end, or a
compiled directory's ir.json (`cvnlc compile MODEL -o DIR`)."""
from __future__ import annotations

from pathlib import Path

from cvnl_lang.diagnostics import Diagnostic, ModelError


def load_ir(path):
    """A SystemIR from a .net file or DIR/ir.json; a ModelError (E101) when there is neither."""
    from cvnl_lang.compiler.ir import SystemIR
    path = Path(path)
    if path.is_dir():
        ir_file = path / "ir.json"
        if not ir_file.is_file():
            raise ModelError([Diagnostic("E101", f"{path} is a directory without ir.json",
                                         hint="run `cvnlc compile MODEL -o DIR` first, or pass the .net file")])
        try:
            return SystemIR.loads(ir_file.read_text(encoding="utf-8"))
        except (ValueError, KeyError, TypeError) as e:
            raise ModelError([Diagnostic("E101", f"{ir_file} is not a valid cvnl IR file: {type(e).__name__}: {e}")])
    if not path.is_file():
        raise ModelError([Diagnostic("E101", f"no such file or directory: {path}")])
    from cvnl_lang.semantics import load_model
    return load_model(path)
