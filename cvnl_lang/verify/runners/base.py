"""The runner contract: a solver that re-checks one emitted SMT-LIB file.

Each runner declares ``name``, ``dialect`` (which emitted files it reads), ``functions`` (elementary functions it
interprets), ``delta_complete``, and provides ``available()``, ``version()``, ``run(file, timeout) -> Answer`` and a
pure ``parse_output(stdout, stderr) -> Answer`` (tested on recorded outputs). ``run`` always enforces a wall-clock
timeout by running the solver in a child process.
"""
from __future__ import annotations

import subprocess
import time
from pathlib import Path

from cvnl_lang.verify.runners.answer import ERROR, REFUTED, TIMEOUT, UNKNOWN, Answer

UNINTERPRETED_HEADER = "; uninterpreted: "


def declared_uninterpreted(path: Path) -> list[str]:
    """Functions the file declares without definition (header line written by the SMT-LIB back end)."""
    try:
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                if not line.startswith(";"):
                    break
                if line.startswith(UNINTERPRETED_HEADER):
                    return line[len(UNINTERPRETED_HEADER):].split("(")[0].split()
    except OSError:
        return []
    return []


def interpreted_functions(dialect_name: str) -> frozenset[str]:
    """The elementary functions a dialect's files give their real meaning (native or defined exactly)."""
    from cvnl_lang.compiler.backends.smtlib.dialects import dialect

    d = dialect(dialect_name)
    return frozenset(d.native) | frozenset(d.defined)


class Runner:
    name = "?"
    dialect = "?"
    functions: frozenset[str] = frozenset()
    delta_complete = False
    how_to_install = ""

    def available(self) -> bool:
        raise NotImplementedError

    def version(self) -> str | None:
        raise NotImplementedError

    def command(self, file: Path, timeout: float) -> list[str]:
        raise NotImplementedError

    @staticmethod
    def parse_output(stdout: str, stderr: str) -> Answer:
        raise NotImplementedError

    def run(self, file, timeout: float = 60.0) -> Answer:
        file = Path(file)
        t0 = time.monotonic()
        try:
            proc = subprocess.run(self.command(file, timeout), capture_output=True, text=True,
                                  timeout=timeout + 5.0)
        except subprocess.TimeoutExpired:
            return Answer(TIMEOUT, message=f"no answer within {timeout:g} s", seconds=time.monotonic() - t0)
        except OSError as e:
            return Answer(ERROR, message=f"cannot start {self.name}: {e}", seconds=time.monotonic() - t0)
        ans = self.parse_output(proc.stdout, proc.stderr)
        ans.seconds = time.monotonic() - t0
        if ans.kind == UNKNOWN and "timeout" in ans.message.lower():
            ans.kind = TIMEOUT
        if ans.kind == REFUTED:
            unint = declared_uninterpreted(file)
            if unint:  # a model of a formula with uninterpreted tanh/exp need not respect the real functions
                return Answer(UNKNOWN, point=ans.point, exact=ans.exact, seconds=ans.seconds,
                              message=f"sat with uninterpreted {', '.join(unint)}: not a refutation")
        return ans
