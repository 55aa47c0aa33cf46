"""Run z3 or cvc5 (their PyPI bindings) on one SMT-LIB file, in a child process so that the parent can enforce a
hard wall-clock timeout. Prints a small line protocol read by ``parse_output``:

    result: unsat | sat | unknown
    reason: <text>                     (unknown)
    model: <name> = <exact rational>   (sat; "~" instead of "=" for a decimal approximation)
    error: <text>
usage: python -m cvnl_lang.verify.runners._solve_main {z3|cvc5} FILE TIMEOUT_MS
"""
from __future__ import annotations

import sys


def _z3(path: str, timeout_ms: int) -> None:
    import z3

    assertions = z3.parse_smt2_file(path)
    s = z3.Solver()
    s.set("timeout", timeout_ms)
    s.add(assertions)
    r = s.check()
    if r == z3.unsat:
        print("result: unsat")
    elif r == z3.sat:
        print("result: sat")
        m = s.model()
        for d in sorted(m.decls(), key=lambda d: d.name()):
            if d.arity() != 0:
                continue
            v = m[d]
            if z3.is_rational_value(v):
                print(f"model: {d.name()} = {v.numerator_as_long()}/{v.denominator_as_long()}")
            elif z3.is_algebraic_value(v):
                print(f"model: {d.name()} ~ {v.approx(30).as_decimal(30).rstrip('?')}")
            else:
                print(f"model: {d.name()} ~ {v}")
    else:
        print("result: unknown")
        print(f"reason: {s.reason_unknown()}")


def _transcendental_symbols() -> tuple[str, ...]:
    """How the cvc5 files spell the transcendental functions (native, macro or declared name);
    read from the table alone, so a solver child does not import the printer (and sympy)."""
    from cvnl_lang import functions

    return tuple(functions.smt_spelling(f.name, "cvc5") for f in functions.TABLE if f.transcendental)


def _cvc5(path: str, timeout_ms: int) -> None:
    import cvc5

    tm = cvc5.TermManager()
    s = cvc5.Solver(tm)
    s.setOption("tlimit-per", str(timeout_ms))
    s.setOption("produce-models", "true")
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    if not any(f"({fn} " in text for fn in _transcendental_symbols()):
        # cylindrical algebraic coverings: complete for polynomial real arithmetic (cvc5's default
        # incremental linearisation often times out on small polynomial problems); not for exp/sin
        s.setOption("nl-cov", "true")
    sm = cvc5.SymbolManager(tm)
    p = cvc5.InputParser(s, sm)
    p.setFileInput(cvc5.InputLanguage.SMT_LIB_2_6, path)
    answer = None
    while True:
        cmd = p.nextCommand()
        if cmd.isNull():
            break
        if cmd.getCommandName() == "check-sat":
            answer = s.checkSat()
            break
        out = cmd.invoke(s, sm)
        if out and "error" in out:
            print(f"error: {out.strip()}")
            return
    if answer is None:
        print("error: no check-sat in file")
    elif answer.isUnsat():
        print("result: unsat")
    elif answer.isSat():
        print("result: sat")
        for t in sorted(sm.getDeclaredTerms(), key=str):
            if t.getSort().isFunction():
                continue
            v = s.getValue(t)
            if v.isRealValue():
                q = v.getRealValue()
                print(f"model: {t} = {q.numerator}/{q.denominator}")
            else:
                print(f"model: {t} ~ {v}")
    else:
        print("result: unknown")
        print(f"reason: {answer.getUnknownExplanation()}")


def main(argv: list[str]) -> int:
    solver, path, timeout_ms = argv[0], argv[1], int(argv[2])
    try:
        {"z3": _z3, "cvc5": _cvc5}[solver](path, timeout_ms)
    except Exception as e:  # parse errors and solver exceptions become a protocol line
        msg = " ".join(str(e).split())
        print(f"error: {type(e).__name__}: {msg}")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
