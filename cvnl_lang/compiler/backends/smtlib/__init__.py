"""SMT-LIB back end: one file per obligation (its negation), exact numerals, dialects dreal / z3 / cvc5.

Public API: ``obligation_to_smt(ob, dialect)``, ``emit_obligations(obs, out_dir, dialects)``,
``emit_for_levels(ir, der, levels, out_dir)`` (``cvnlc compile --levels``), ``emit_for_run(ir, der, record, out_dir)``
(``cvnlc emit-smt``). The names are loaded on first use, so that reading the dialects (a solver
process, the runners) does not import sympy and the printers."""
from cvnl_lang.compiler.backends.smtlib.dialects import DIALECTS

_LAZY = {"emit_obligations": "emit", "obligation_to_smt": "emit", "compile_outputs": "levels",
         "emit_for_levels": "levels", "emit_for_run": "levels", "obligations_for_levels": "levels",
         "obligations_for_run": "levels"}

__all__ = ["DIALECTS", *_LAZY]


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)
