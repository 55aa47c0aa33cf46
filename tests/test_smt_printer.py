"""SMT-LIB printer: exact numerals, dialect rules, neural macros (with arguments) and their chain-rule gradient."""
from __future__ import annotations

import math
import re
from fractions import Fraction

import numpy as np
import pytest

from cvnl_lang.compiler.backends.smtlib.emit import obligation_to_smt
from cvnl_lang.compiler.backends.smtlib.numerals import precision_literal, real_literal, terminating_decimal
from cvnl_lang.compiler.passes import obligations as O
from cvnl_lang.compiler.passes.candidates import mlp_forward, neural_candidate, quadratic_candidate
from cvnl_lang.compiler.passes.derive import derive
from ir_fixtures import vdp10


def test_exact_numerals():
    assert real_literal(Fraction(1, 4)) == "0.25"
    assert real_literal(Fraction(-3)) == "(- 3.0)"
    assert real_literal(Fraction(1, 3)) == "(/ 1.0 3.0)"
    assert real_literal(Fraction(-2, 7)) == "(- (/ 2.0 7.0))"
    assert real_literal(Fraction(1, 10000)) == "0.0001"
    assert real_literal(0.1) == "0.1000000000000000055511151231257827021181583404541015625"
    assert Fraction(real_literal(0.1)) == Fraction(0.1)
    assert precision_literal("1e-4") == "0.0001" and precision_literal("0.001") == "0.001"
    for q in [Fraction(7, 8), Fraction(123456789, 10 ** 12), Fraction(5, 2 ** 40)]:
        assert Fraction(terminating_decimal(q)) == q


@pytest.fixture(scope="module")
def vdp():
    ir = vdp10(3)
    return ir, derive(ir)


def net(der, name="S1", widths=(4, 3), seed=1):
    rng = np.random.default_rng(seed)
    layers, n_in = [], 2
    for w in widths:
        layers.append((rng.normal(size=(w, n_in)), rng.normal(size=w) * 0.2))
        n_in = w
    layers.append((rng.normal(size=(1, n_in)), np.array([0.05])))
    return neural_candidate(der, name, layers)


def test_dialect_rules(vdp):
    ir, der = vdp
    ob = O.roa(ir, der, net(der), "0.1", "0.5", "1e-4")
    dre, z3t, cvc = (obligation_to_smt(ob, d) for d in ("dreal", "z3", "cvc5"))
    assert "(set-option :precision 0.0001)" in dre and "(set-logic QF_NRA)" in dre
    assert "(tanh " in dre and "declare-fun tanh" not in dre
    assert "(set-logic ALL)" in z3t and "(declare-fun tanh (Real) Real)" in z3t and "; uninterpreted: tanh" in z3t
    assert "(tanh " not in cvc and "cvnl_tanh" in cvc and "(exp " in cvc
    for text in (dre, z3t, cvc):
        body = "\n".join(l for l in text.splitlines() if not l.startswith(";"))
        assert not re.search(r"(?<![\w.])-\d", body), "negative literal token"
        assert not re.search(r"\d[eE][-+]?\d", body), "exponent literal"
        assert not re.search(r"\(define-fun \S+ \(\) ", body), "0-ary define-fun"
        assert "(let " not in body
        # every declared variable is bounded below and above
        for v in re.findall(r"\(declare-fun (\S+) \(\) Real\)", body):
            num = r"(\(- [0-9.]+\)|[0-9.]+)"
            assert re.search(rf"\(assert \(<= {num} {re.escape(v)}\)\)", body)
            assert re.search(rf"\(assert \(<= {re.escape(v)} {num}\)\)", body)
        assert body.endswith("(check-sat)\n(exit)") and text.endswith("(exit)\n")


def test_query_obligations_are_not_emitted(vdp):
    ir, der = vdp
    with pytest.raises(ValueError):
        obligation_to_smt(O.local(ir, der, "S1", "0.1"), "z3")


# ---- a tiny evaluator of the emitted macros, to check V and its gradient against numpy independently
def _tokens(text):
    return re.findall(r"\(|\)|[^\s()]+", text)


def _parse(tokens):
    tok = tokens.pop(0)
    if tok == "(":
        out = []
        while tokens[0] != ")":
            out.append(_parse(tokens))
        tokens.pop(0)
        return out
    return tok


def _eval(e, env, macros):
    if isinstance(e, str):
        if e in env:
            return env[e]
        return float(Fraction(e))
    op, args = e[0], e[1:]
    if op in macros:
        params, body = macros[op]
        vals = [_eval(a, env, macros) for a in args]
        return _eval(body, dict(zip(params, vals)), macros)
    vals = [_eval(a, env, macros) for a in args]
    if op == "+":
        return sum(vals)
    if op == "-":
        return -vals[0] if len(vals) == 1 else vals[0] - sum(vals[1:])
    if op == "*":
        return math.prod(vals)
    if op == "/":
        return vals[0] / vals[1]
    if op == "tanh":
        return math.tanh(vals[0])
    if op == "exp":
        return math.exp(vals[0])
    raise KeyError(op)


def _macros(text):
    macros = {}
    for line in text.splitlines():
        if line.startswith("(define-fun"):
            e = _parse(_tokens(line))
            macros[e[1]] = ([p[0] for p in e[2]], e[4])
    return macros


@pytest.mark.parametrize("dialect", ["dreal", "cvc5"])
@pytest.mark.parametrize("widths", [(4, 3), (3, 3, 2)])
def test_neural_macros_compute_V_and_its_gradient(vdp, dialect, widths):
    ir, der = vdp
    cand = net(der, widths=widths)
    nf = cand.functions["V_S1"]
    macros = _macros(obligation_to_smt(O.roa(ir, der, cand, "0.1", "0.5", "1e-4"), dialect))
    rng = np.random.default_rng(5)
    for _ in range(5):
        p = rng.uniform([-2.5, -5.5], [2.5, 5.5])
        env = {"in0": p[0], "in1": p[1]}
        v = _eval(["V_S1", "in0", "in1"], env, macros)
        assert v == pytest.approx(mlp_forward(nf, p[None, :])[0], rel=1e-12, abs=1e-12)
        for m in range(2):
            h = 1e-6
            e = np.zeros(2)
            e[m] = h
            fd = (mlp_forward(nf, (p + e)[None, :])[0] - mlp_forward(nf, (p - e)[None, :])[0]) / (2 * h)
            g = _eval([f"V_S1.grad{m}", "in0", "in1"], env, macros)
            assert g == pytest.approx(fd, rel=1e-6, abs=1e-7)


def test_quadratic_file_is_the_exact_negation(vdp):
    ir, der = vdp
    q = quadratic_candidate(der, "S1")
    text = obligation_to_smt(O.roa(ir, der, q, "0.2243", "1.9588", "1e-4"), "z3")
    assert "(assert (<= 0.2243 " in text and " 1.9588))" in text
    assert re.search(r"\(assert \(> .* \(- 0\.0001\)\)\)", text)
    assert "1.425" in text  # P11 = mu/2 + 1/mu = 57/40 exactly


def test_fast_float_literals_equal_the_exact_fraction_expansion():
    """Network weights print through Decimal(float); the text must be the exact terminating decimal
    of the float64 (the Fraction path), for random bit patterns (tiny, huge, subnormal) and -0.0."""
    import math
    import random
    import struct
    from fractions import Fraction

    from cvnl_lang.compiler.backends.smtlib.numerals import float_literal, real_literal, terminating_decimal

    def exact(x):
        q = Fraction(x)
        return f"(- {terminating_decimal(-q)})" if q < 0 else terminating_decimal(q)
    rng = random.Random(7)
    values = [0.0, -0.0, 1.0, 0.5, 0.1, -2.0, 1e22, 5e-324, -1.7976931348623157e308]
    values += [struct.unpack("<d", struct.pack("<Q", rng.getrandbits(64)))[0] for _ in range(3000)]
    values += [rng.gauss(0, 1) for _ in range(3000)]
    for x in (v for v in values if math.isfinite(v)):
        assert float_literal(x) == exact(x) == real_literal(x), x
