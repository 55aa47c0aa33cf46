"""External solver runners (dReal, z3, cvc5) re-checking emitted SMT-LIB files; see ``base`` for the contract."""
from cvnl_lang.verify.runners.answer import (ANSWER_KINDS, DELTA_SAT, ERROR, PROVED, REFUTED, TIMEOUT, UNKNOWN,
                                             Answer)
from cvnl_lang.verify.runners.registry import all_runners, available_runners, get_runner

__all__ = ["Answer", "ANSWER_KINDS", "PROVED", "REFUTED", "DELTA_SAT", "UNKNOWN", "TIMEOUT", "ERROR",
           "all_runners", "available_runners", "get_runner"]
