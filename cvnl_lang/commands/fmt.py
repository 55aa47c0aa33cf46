"""`cvnlc fmt FILE [--check | -i]`: print the canonical form; --check exits 3 if the file is not
canonical; -i rewrites the file in place (atomically)."""
from __future__ import annotations

from cvnl_lang.fsutil import atomic_write_text

import sys
from pathlib import Path

HELP = "print the canonical form of a .net file"


def add_arguments(parser) -> None:
    parser.add_argument("file", help="the .net file")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true", help="exit 3 if the file is not in canonical form")
    mode.add_argument("-i", "--in-place", action="store_true", help="rewrite the file in canonical form")


def write_atomically(path: Path, text: str) -> None:
    atomic_write_text(path, text)


def run(args) -> int:
    from cvnl_lang.syntax.parser import parse_file
    from cvnl_lang.syntax.unparse import format_module

    path = Path(args.file)
    module = parse_file(path)  # ModelError -> diagnostics, exit 3
    text = format_module(module)
    original = path.read_text(encoding="utf-8")
    if args.check:
        if text != original:
            print(f"{path}: not in canonical form (run `cvnlc fmt -i {path}`)", file=sys.stderr)
            return 3
        return 0
    if args.in_place:
        if text != original:
            write_atomically(path, text)
        return 0
    sys.stdout.write(text)
    return 0
