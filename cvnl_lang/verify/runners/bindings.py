"""z3 and cvc5 through their PyPI bindings, each in a child process (``_solve_main``) with a hard timeout."""
from __future__ import annotations

import importlib.util
import sys
from fractions import Fraction
from pathlib import Path

from cvnl_lang.verify.runners.answer import ERROR, PROVED, REFUTED, UNKNOWN, Answer
from cvnl_lang.verify.runners.base import Runner, interpreted_functions


def parse_protocol(stdout: str, stderr: str) -> Answer:
    """Read the line protocol printed by ``_solve_main``."""
    result, reason, point, exact, errors = None, "", {}, True, []
    for line in stdout.splitlines():
        key, _, rest = line.partition(": ")
        if key == "result":
            result = rest.strip()
        elif key == "reason":
            reason = rest.strip()
        elif key == "model":
            if " = " in rest:
                name, val = rest.split(" = ", 1)
                q = Fraction(val.strip())
                point[name.strip()] = str(q)
            elif " ~ " in rest:
                name, val = rest.split(" ~ ", 1)
                point[name.strip()] = val.strip()
                exact = False
        elif key == "error":
            errors.append(rest.strip())
    if errors:
        return Answer(ERROR, message="; ".join(errors))
    if result == "unsat":
        return Answer(PROVED)
    if result == "sat":
        return Answer(REFUTED, point=point, exact=exact)
    if result == "unknown":
        return Answer(UNKNOWN, message=reason)
    tail = (stderr.strip().splitlines() or ["no output"])[-1]
    return Answer(ERROR, message=f"unexpected solver output: {tail}")


class _BindingRunner(Runner):
    module = "?"

    def available(self) -> bool:
        return importlib.util.find_spec(self.module) is not None

    def command(self, file: Path, timeout: float) -> list[str]:
        return [sys.executable, "-m", "cvnl_lang.verify.runners._solve_main", self.name, str(file),
                str(max(1, int(timeout * 1000)))]

    @staticmethod
    def parse_output(stdout: str, stderr: str) -> Answer:
        return parse_protocol(stdout, stderr)


class Z3Runner(_BindingRunner):
    name = "z3"
    dialect = "z3"
    module = "z3"
    functions = interpreted_functions("z3")  # tanh/exp/sin ... are uninterpreted there: unsat only
    delta_complete = False
    how_to_install = "pip install z3-solver"

    def version(self) -> str | None:
        if not self.available():
            return None
        import z3
        return z3.get_version_string()


class Cvc5Runner(_BindingRunner):
    name = "cvc5"
    dialect = "cvc5"
    module = "cvc5"
    functions = interpreted_functions("cvc5")
    delta_complete = False
    how_to_install = "pip install cvc5"

    def version(self) -> str | None:
        if not self.available():
            return None
        import cvc5
        return getattr(cvc5, "__version__", "unknown")
