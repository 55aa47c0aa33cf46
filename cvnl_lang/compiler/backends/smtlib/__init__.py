"""SMT-LIB back end: one file per obligation (its negation), exact numerals, dialects dreal / z3 / cvc5.

Public API: ``obligation_to_smt(ob, dialect)``, ``emit_obligations(obs, out_dir, dialects)``,
``emit_for_levels(ir, der, levels, out_dir)`` (``cvnlc compile --levels``), ``emit_for_run(ir, der, record, out_dir)``
(``cvnlc emit-smt``)."""
from cvnl_lang.compiler.backends.smtlib.dialects import DIALECTS
from cvnl_lang.compiler.backends.smtlib.emit import emit_obligations, obligation_to_smt
from cvnl_lang.compiler.backends.smtlib.levels import (compile_outputs, emit_for_levels, emit_for_run, obligations_for_levels,
                                                       obligations_for_run)

__all__ = ["DIALECTS", "compile_outputs", "obligation_to_smt", "emit_obligations", "emit_for_levels", "emit_for_run",
           "obligations_for_levels", "obligations_for_run"]
