"""dReal 4 (delta-complete): the binary from ``CVNL_DREAL`` or ``dreal`` on PATH.

dReal exits 0 even after a syntax error, so its answer is read from stdout only: ``unsat`` (proved: even the
delta-weakening of the negation is unsatisfiable) or ``delta-sat with delta = ...`` followed, with ``--model``, by
lines ``name : [lo, hi]`` (a candidate box, never a proof or a refutation). Anything else is an ERROR.
The Python binding (``import dreal``) builds formulas in Python and cannot read SMT-LIB files, so it is reported in
the version string but file checks need the binary.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

from cvnl_lang.verify.runners.answer import DELTA_SAT, ERROR, PROVED, Answer
from cvnl_lang.verify.runners.base import Runner, interpreted_functions

_BOX_LINE = re.compile(r"^\s*(\S+)\s*:\s*\[\s*([^,\]]+)\s*,\s*([^\]]+?)\s*\]")


class DrealRunner(Runner):
    name = "dreal"
    dialect = "dreal"
    functions = interpreted_functions("dreal")
    delta_complete = True
    how_to_install = ("install dReal 4 (https://github.com/dreal/dreal4) and put `dreal` on PATH, "
                      "or set CVNL_DREAL=/path/to/dreal")

    def binary(self) -> str | None:
        env = os.environ.get("CVNL_DREAL")
        if env:
            return env if (Path(env).is_file() and os.access(env, os.X_OK)) else None
        return shutil.which("dreal")

    def available(self) -> bool:
        return self.binary() is not None

    def version(self) -> str | None:
        b = self.binary()
        if b is None:
            return None
        try:
            out = subprocess.run([b, "--version"], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return (out.stdout.strip() or out.stderr.strip() or "unknown").splitlines()[0]

    def command(self, file: Path, timeout: float) -> list[str]:
        return [self.binary() or "dreal", "--model", str(file)]

    @staticmethod
    def parse_output(stdout: str, stderr: str) -> Answer:
        lines = [ln.strip() for ln in stdout.splitlines() if ln.strip()]
        err = stderr.strip()
        if not lines:
            return Answer(ERROR, message=err.splitlines()[-1] if err else "no output")
        first = lines[0]
        if first == "unsat" and len(lines) == 1 and not _looks_like_error(err):
            return Answer(PROVED)
        if first.startswith("delta-sat"):
            box = {}
            for ln in lines[1:]:
                m = _BOX_LINE.match(ln)
                if m:
                    box[m.group(1)] = (m.group(2).strip(), m.group(3).strip())
            return Answer(DELTA_SAT, box=box, message=first)
        return Answer(ERROR, message=(err.splitlines()[-1] if err else first))


def _looks_like_error(stderr: str) -> bool:
    s = stderr.lower()
    return any(w in s for w in ("error", "exception", "unexpected", "syntax"))
