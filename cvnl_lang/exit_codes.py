"""The exit status of every cvnlc command (the README lists them under "Commands"): shared by the CLI and the jobs it runs."""
from __future__ import annotations

EXIT_OK = 0            # certified / proved / the check passed
EXIT_REFUTED = 1       # a counterexample, or a re-check that failed
EXIT_UNKNOWN = 2       # nothing proved either way (a timeout is never a proof)
EXIT_MODEL = 3         # bad input: a diagnostic with file:line:col
EXIT_TOOL = 4          # an optional external tool is missing
EXIT_INTERNAL = 70     # a bug: please report it
EXIT_INTERRUPTED = 130  # 128 + SIGINT; SIGTERM gives 143

_BY_RESULT = {"certified": EXIT_OK, "refuted": EXIT_REFUTED}


def for_result(result: str) -> int:
    """A verification's exit status from its result ("certified", "refuted", anything else: unknown)."""
    return _BY_RESULT.get(result, EXIT_UNKNOWN)
