"""The table of elementary functions (cvnl_lang/functions.py) and every layer that reads it.

Every consumer knows exactly the table's functions; each function's interval, affine and arb
enclosures contain its true values (arb at 200 bits and more), adversarial inputs included; the
torch, math and casadi versions agree; the table's derivative is sympy's; each SMT-LIB dialect
prints what the table says."""
from __future__ import annotations

import ast
import math
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import flint
import numpy as np
import pytest
import sympy as sp
import torch

from cvnl_lang import functions
from cvnl_lang.functions import TABLE

ROOT = Path(__file__).resolve().parents[1]
NAMES = set(functions.names())
CLASS_NAMES = {f.name for f in TABLE if f.sympy_class}
F64 = torch.float64
TRUTH_PREC = 200
t = sp.Symbol("t", real=True)


# ------------------------------------------------------------------ every consumer, exactly the table
def test_front_end_names_and_no_heavy_import():
    from cvnl_lang.compiler import ir
    assert ir.FUNCTIONS == functions.names() and "atan" in ir.FUNCTIONS
    code = ("import sys; import cvnl_lang.functions, cvnl_lang.semantics; "
            "print(sorted(m for m in ('sympy', 'torch', 'flint', 'casadi', 'numpy') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert r.stdout.strip() == "[]", r.stdout


def test_every_consumer_has_exactly_the_table_names():
    from cvnl_lang.compiler import symbolic
    from cvnl_lang.compiler.backends.smtlib import printer
    from cvnl_lang.compiler.backends.training import torch_printer
    from cvnl_lang.compiler.passes import casadi_functions
    from cvnl_lang.verify.arb import compiled, elementary, serialize
    from cvnl_lang.verify.builtin import affine, interval, points, program
    from cvnl_lang.verify.check import model

    assert set(symbolic._FUNCS) == NAMES
    assert set(model._FUNCS) == NAMES
    assert set(torch_printer._TORCH_FUNCS) == NAMES and set(torch_printer._MATH_FUNCS) == NAMES
    assert set(interval.UNARY_I) == NAMES | {"neg", "inv"}
    assert set(points._UNARY) == NAMES | {"neg", "inv"}
    assert affine.MEAN_VALUE_OPS | {"abs"} == NAMES | {"powi", "inv"}
    # sympy writes sqrt(x) as a power: every walker of sympy trees meets the other functions as classes
    assert set(program.UNARY.values()) == CLASS_NAMES == NAMES - {"sqrt"}
    assert set(printer._FUNC_NAMES.values()) == CLASS_NAMES
    assert set(serialize._FNS) == CLASS_NAMES and set(serialize._FN_NAMES.values()) == CLASS_NAMES
    assert set(casadi_functions._UNARY) == set(functions.sympy_classes())
    assert set(elementary.RULES) == CLASS_NAMES
    assert set(compiled._UNARY) == set(functions.sympy_classes())
    # dedicated rules exist only for table functions; the non-monotone ones must have one
    assert set(interval.DEDICATED) == {f.name for f in TABLE if f.monotone is None}
    assert set(elementary.DEDICATED) <= CLASS_NAMES
    assert set(affine.DERIVATIVE) <= NAMES | {"inv"}


def test_dialects_and_runners_follow_the_table():
    from cvnl_lang.compiler.backends.smtlib.dialects import BY_NAME, uninterpreted_reason
    from cvnl_lang.verify.runners.bindings import Cvc5Runner, Z3Runner
    from cvnl_lang.verify.runners.dreal import DrealRunner

    assert set(BY_NAME) == set(functions.SMT_DIALECTS)
    for name, d in BY_NAME.items():
        native, defined, unint = set(d.native), set(d.defined), set(d.uninterpreted)
        assert native | defined | unint == NAMES
        assert not (native & defined or native & unint or defined & unint)
        for fn in unint:
            assert uninterpreted_reason(name, fn)
    for runner in (DrealRunner, Z3Runner, Cvc5Runner):
        d = BY_NAME[runner.dialect]
        assert runner.functions == set(d.native) | set(d.defined)
    assert BY_NAME["dreal"].native["atan"] == "arctan" and BY_NAME["cvc5"].native["atan"] == "arctan"
    assert "atan" in BY_NAME["z3"].uninterpreted


def _table_names_in(node) -> set[str]:
    out = set()
    items = []
    if isinstance(node, ast.Dict):
        items = [k for k in node.keys if k is not None]
    elif isinstance(node, (ast.Set, ast.Tuple, ast.List)):
        items = node.elts
    for it in items:
        if isinstance(it, ast.Constant) and isinstance(it.value, str) and it.value in NAMES:
            out.add(it.value)
        elif isinstance(it, ast.Attribute) and isinstance(it.value, ast.Name) and it.value.id in ("sp", "sympy"):
            name = functions.needs_name(getattr(sp, it.attr, None))
            if name:
                out.add(name)
    return out


def test_no_hand_kept_copy_of_the_table_is_left():
    """A dict, set, tuple or list literal naming five or more table functions outside the table
    is a copy that the next function would have to be added to by hand."""
    offenders = []
    for path in sorted((ROOT / "cvnl_lang").rglob("*.py")):
        if path.name == "functions.py" and path.parent.name == "cvnl_lang":
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            found = _table_names_in(node)
            if len(found) >= 5:
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}: {sorted(found)}")
    assert not offenders, "\n".join(offenders)


def test_needs_name():
    from sympy.core.function import AppliedUndef
    assert functions.needs_name(sp.Abs) == "abs" and functions.needs_name(sp.atan) == "atan"
    assert functions.needs_name(type(sp.atan(t))) == "atan" and functions.needs_name(type(sp.tanh(t))) == "tanh"
    assert functions.needs_name(sp.Pow) is None and functions.needs_name(sp.asin) is None
    assert functions.needs_name(sp.Function("V_S1")) is None and functions.needs_name(AppliedUndef) is None
    assert functions.needs_name(None) is None


# ------------------------------------------------------------------ the front end
def test_front_end_constants():
    from cvnl_lang.semantics.values import approx_apply, exact_call
    for f in TABLE:
        if f.at_zero is not None:
            assert exact_call(f.name, Fraction(0)) == f.at_zero
            assert approx_apply(f.name, 0.0) == f.at_zero
    assert exact_call("atan", Fraction(1)) is None
    assert approx_apply("atan", 1.0) == math.atan(1.0)
    assert functions.python_function("abs") is abs and functions.python_function("atan") is math.atan


# ------------------------------------------------------------------ truth at 200 bits
def _truth(name: str, x: float, prec: int = TRUTH_PREC):
    """A ball containing f(x) for the exact float x (None where x is outside the domain)."""
    flint.ctx.prec = prec
    X = flint.arb(x)
    if name == "log" and not x > 0 or name == "sqrt" and not x >= 0:
        return None
    if name == "abs":
        return abs(X)
    return getattr(X, functions.get(name).arb)()


def _contains(lo: float, hi: float, truth) -> bool:
    return bool(truth >= flint.arb(lo)) and bool(truth <= flint.arb(hi))


def _encloses(name: str, x: float, lo: float, hi: float) -> bool:
    """f(x) in [lo, hi], decided at increasing precision (cos(1e-200) = 1 - 5e-401 sits closer to
    the float 1.0 than a 200-bit ball can tell)."""
    for prec in (TRUTH_PREC, 1000, 4000):
        truth = _truth(name, x, prec)
        if _contains(lo, hi, truth):
            return True
        if not (truth.overlaps(flint.arb(lo)) or truth.overlaps(flint.arb(hi))):
            return False   # decided: outside
    # tanh(-1e308) = -1 + 2e-(2e308) is below any precision: an end at the function's declared
    # range bound holds because every value lies strictly inside that range
    m = functions.get(name).monotone
    return m is not None and ((lo == m.range_lo and bool(truth <= flint.arb(hi)))
                              or (hi == m.range_hi and bool(truth >= flint.arb(lo))))


def _ulps(x: float, k: int = 2):
    out, a, b = [x], x, x
    for _ in range(k):
        a, b = math.nextafter(a, -math.inf), math.nextafter(b, math.inf)
        out += [a, b]
    return out


TINY = [5e-324, 1e-310, 2.2250738585072014e-308, 1e-300, 1e-200, 1e-20, 1e-8]
HUGE = [1e8, 1e16, 2.0 ** 52, 1e100, 1e300, 1.7976931348623157e308]
ADVERSARIAL = sorted({0.0, -0.0, *TINY, *[-v for v in TINY], *HUGE, *[-v for v in HUGE],
                      *_ulps(1.0), *_ulps(-1.0), *_ulps(0.5), *_ulps(math.pi / 2), *_ulps(-math.pi / 2),
                      *_ulps(math.pi), *_ulps(709.782712893384), *_ulps(-745.1332191019411), 0.1, -0.1, 3.0, -7.5,
                      20.0, 40.0})


def _interval_point(name, xs):
    from cvnl_lang.verify.builtin.interval import UNARY_I
    p = torch.tensor(xs, dtype=F64)
    lo, hi = UNARY_I[name]((p, p))
    return lo.tolist(), hi.tolist()


@pytest.mark.parametrize("name", functions.names())
def test_interval_point_enclosures_contain_the_truth(name):
    lo, hi = _interval_point(name, ADVERSARIAL)
    for x, a, b in zip(ADVERSARIAL, lo, hi):
        truth = _truth(name, x)
        if name in ("tan",) and abs(x) > 1e6:
            assert a == -math.inf and b == math.inf, (x, a, b)   # poles are not located that far out
            continue
        if truth is None:
            assert a == -math.inf and b == math.inf, (name, x, a, b)   # off the domain: no claim
            continue
        assert _encloses(name, x, a, b), (name, x, a, b, truth)
        next_to_pole = name == "tan" and abs(abs(x) - math.pi / 2) < 1e-9   # not decided there: whole line
        if math.isfinite(x) and abs(x) < 1e6 and abs(float(truth.mid())) < 1e300 and not next_to_pole:
            # tight where nothing overflows: a few ulps, not a wide safety margin
            assert b - a <= 1e-12 * max(1.0, abs(float(truth.mid()))) + 1e-290, (name, x, a, b)


@pytest.mark.parametrize("name", functions.names())
def test_interval_box_enclosures_contain_sampled_values(name):
    from cvnl_lang.verify.builtin.interval import UNARY_I
    rng = np.random.default_rng(hash(name) % 2 ** 32)
    ends = [(-1e300, 1e300), (-3.0, 3.0), (0.0, 1e-300), (-1e-300, 0.0), (0.5, 2.0), (-40.0, 40.0),
            (1.0, math.nextafter(1.0, 2.0)), (math.nextafter(0.0, -1.0), math.nextafter(0.0, 1.0)), (100.0, 1e5)]
    ends += [tuple(sorted(rng.uniform(-5, 5, 2))) for _ in range(20)]
    lo = torch.tensor([a for a, _ in ends], dtype=F64)
    hi = torch.tensor([b for _, b in ends], dtype=F64)
    elo, ehi = UNARY_I[name]((lo, hi))
    for (a, b), L, H in zip(ends, elo.tolist(), ehi.tolist()):
        assert L <= H
        for x in [a, b, *np.linspace(a, b, 7).tolist()]:
            if _truth(name, x) is not None:
                assert _encloses(name, x, L, H), (name, a, b, x, L, H)
        if (name == "log" and a <= 0) or (name == "sqrt" and a < 0):
            assert L == -math.inf and H == math.inf


def test_atan_range_and_monotone_enclosure():
    """atan's enclosure is clamped inside (-pi/2 - ulp, pi/2 + ulp) and its ends never cross pi/2."""
    flint.ctx.prec = TRUTH_PREC
    lo, hi = _interval_point("atan", [math.inf, -math.inf, 1e300, -1e300])
    assert max(hi) == functions.HALF_PI_UP and min(lo) == -functions.HALF_PI_UP
    assert flint.arb.pi() / 2 < flint.arb(functions.HALF_PI_UP)
    assert flint.arb(math.pi / 2) < flint.arb.pi() / 2
    for a, b in zip(lo[:2], hi[:2]):
        assert -functions.HALF_PI_UP <= a <= b <= functions.HALF_PI_UP


# ------------------------------------------------------------------ affine (mean-value forms)
@pytest.mark.parametrize("name", sorted(NAMES))
def test_affine_enclosures_contain_sampled_values(name):
    """Programs applying f to a linear form; the affine pass's enclosure of each box (and of the
    intersection with the interval pass) contains f at sampled points, evaluated in arb."""
    from cvnl_lang.verify.builtin import affine, interval
    from cvnl_lang.verify.builtin.program import compile_program

    x, y = sp.symbols("x y", real=True)
    build = functions.sympy_functions()[name]
    arg = {"log": x - y / 3 + sp.Rational(3, 2), "sqrt": x - y / 3 + sp.Rational(3, 2),
           "tan": x / 2 + y / 6}.get(name, 2 * x + y / 3)   # tan: away from its poles
    prog = compile_program((x, y), [build(arg) * (1 + x * y / 4)], {})
    rng = np.random.default_rng(5)
    c = rng.uniform(-1, 1, size=(200, 2))
    w = rng.uniform(0, 1, size=(200, 1)) ** 3 * rng.uniform(0, 0.5, size=(200, 2))
    lo, hi = torch.tensor(c - w), torch.tensor(c + w)
    ivals, ist = interval.eval_intervals(prog, {}, lo, hi)
    (alo, ahi), = affine.eval_affine(prog, {}, lo, hi, None, None, [prog.outputs[0]])
    (blo, bhi), = affine.eval_affine(prog, {}, lo, hi, ivals, ist, [prog.outputs[0]])
    flint.ctx.prec = TRUTH_PREC
    for k in range(200):
        for u in rng.uniform(-1, 1, size=(4, 2)).tolist() + [[-1, -1], [1, 1]]:
            px, py = (float(c[k, j] + u[j] * w[k, j]) for j in range(2))
            X, Y = flint.arb(px), flint.arb(py)
            A = {"log": X - Y / 3 + flint.arb(3) / 2, "sqrt": X - Y / 3 + flint.arb(3) / 2,
                 "tan": X / 2 + Y / 6}.get(name, 2 * X + Y / 3)
            if name == "abs":
                v = abs(A)
            elif name == "sqrt":
                v = A.sqrt()
            else:
                v = getattr(A, functions.get(name).arb)()
            v = v * (1 + X * Y / 4)
            if not v.is_finite():
                continue
            for L, H in ((alo[k], ahi[k]), (blo[k], bhi[k])):
                assert _contains(float(L), float(H), v), (name, k, px, py, float(L), float(H))
    # the mean-value form is not vacuous: small boxes get tight enclosures
    small = torch.tensor(w.max(1) < 1e-3)
    assert bool(small.any()) and bool(((bhi - blo)[small] < 0.1).all())


def test_atan_affine_form_is_first_order():
    """atan's form (derivative enclosed from the table's row) carries the true slope: the range of
    atan(x) - x / (1 + x^2 / 3), whose slopes nearly cancel, is 2 h |slope| + O(h^2) wide, far
    below the interval pass's 2 h (|atan'| + |(x / (1 + x^2 / 3))'|)."""
    from cvnl_lang.verify.builtin import affine, interval
    from cvnl_lang.verify.builtin.program import compile_program
    x = sp.Symbol("x", real=True)
    prog = compile_program((x,), [sp.atan(x) - x / (1 + x ** 2 / 3)], {})
    slope = abs(1 / (1 + 0.09) - (1 - 0.09 / 3) / (1 + 0.09 / 3) ** 2)
    for h in (1e-2, 1e-4):
        lo, hi = torch.tensor([[0.3 - h]], dtype=F64), torch.tensor([[0.3 + h]], dtype=F64)
        (a, b), = affine.eval_affine(prog, {}, lo, hi, None, None, [prog.outputs[0]])
        vals, _ = interval.eval_intervals(prog, {}, lo, hi)
        ia, ib = vals[prog.outputs[0]]
        assert float(b - a) <= 2 * h * slope * 1.01 + 5 * h * h
        assert float(b - a) <= 0.02 * float(ib - ia)


# ------------------------------------------------------------------ arb rules (both arb evaluators)
@pytest.mark.parametrize("name", sorted(CLASS_NAMES))
def test_arb_rules_contain_values_and_derivatives(name):
    from cvnl_lang.verify.arb.elementary import RULES
    flint.ctx.prec = 106
    rule = RULES[name]
    d = sp.lambdify(t, functions.get(name).derivative(sp, t), "mpmath")
    rng = np.random.default_rng(3)
    centres = rng.uniform(-3, 3, 40).tolist() + [0.0, 1e-30, -1e-30, 1.0, 25.0]
    for cx in centres:
        for r in (0.0, 1e-9, 1e-3, 0.4):
            if name == "log" and cx - r <= 0:
                assert not rule.phi(flint.arb(cx, r)).is_finite()
                continue
            X = flint.arb(cx, r)
            V = flint.arb.union(*[rule.phi(e) for e in (X.lower(), X.upper())]) if rule.mono else rule.phi(X)
            D = rule.dphi(X)
            for u in (-1.0, -0.3, 0.0, 0.7, 1.0):
                xs = cx + u * r
                if not X.contains(flint.arb(xs)):   # rounded out of the ball
                    continue
                truth = _truth(name, xs, 600)   # far below the 106-bit balls' radii
                flint.ctx.prec = 106
                if V.is_finite():
                    assert V.contains(truth), (name, cx, r, xs)
                if D.is_finite() and not (name == "abs" and xs == 0):
                    dv = float(d(xs))
                    assert bool(D.lower() <= dv + 1e-12 * max(1, abs(dv))) and \
                        bool(D.upper() >= dv - 1e-12 * max(1, abs(dv))), (name, cx, r, xs)
    if name == "atan":   # the generic rule stays finite and tight around 0
        assert rule.dphi(flint.arb(0, 1)).is_finite()
        assert abs(float(rule.dphi(flint.arb(0.5)).mid()) - 0.8) < 1e-15


def test_arb_box_evaluator_and_compiled_program_enclose_atan():
    from cvnl_lang.verify.arb import compiled, forms
    from cvnl_lang.verify.arb.evaluate import BoxEvaluator
    x, y = sp.symbols("x y", real=True)
    e = sp.atan(2 * x - y) * y + sp.atan(x * y) ** 2
    rng = np.random.default_rng(8)
    lo = rng.uniform(-2, 1, size=(30, 2))
    hi = lo + rng.uniform(0, 1, size=(30, 2)) ** 2
    prog = compiled.Program(e, (x, y), {})
    f = prog.run(forms.Batch(lo, hi))
    up, dn = f.upper(), f.lower()
    for k in range(30):
        X, _ = BoxEvaluator((x, y), lo[k].tolist(), hi[k].tolist(), {}).eval(e)
        assert X.is_finite()
        for u in rng.uniform(0, 1, size=(6, 2)).tolist():
            px, py = (float(lo[k, j] + u[j] * (hi[k, j] - lo[k, j])) for j in range(2))
            flint.ctx.prec = 106
            v = (2 * flint.arb(px) - flint.arb(py)).atan() * flint.arb(py) + (flint.arb(px) * flint.arb(py)).atan() ** 2
            assert X.contains(v)
            assert bool(dn[k].lower() <= v) and bool(up[k].upper() >= v)


# ------------------------------------------------------------------ float versions agree
@pytest.mark.parametrize("name", functions.names())
def test_torch_math_casadi_agree(name):
    import casadi as ca

    from cvnl_lang.compiler.passes.casadi_functions import sympy_to_casadi
    row = functions.get(name)
    xs = [v for v in np.linspace(-4, 4, 41).tolist() + [0.3, 1e-8, 12.5]
          if not (name in ("log", "sqrt") and v <= 0)]
    tv = getattr(torch, row.torch)(torch.tensor(xs, dtype=F64)).tolist()
    mv = [functions.python_function(name)(v) for v in xs]
    s = sp.Symbol("s", real=True)
    cx = ca.SX.sym("s")
    cf = ca.Function("f", [cx], [sympy_to_casadi(functions.sympy_functions()[name](s), {s: cx})])
    cv = [float(cf(v)) for v in xs]
    for x, a, b, d in zip(xs, tv, mv, cv):
        truth = float(_truth(name, x).mid())
        for v in (a, b, d):
            assert abs(v - truth) <= 4e-16 * max(1.0, abs(truth)) * 8, (name, x, v, truth)


def test_training_printer_prints_atan():
    from cvnl_lang.compiler.backends.training.torch_printer import TorchPrinter
    from cvnl_lang.compiler.ir import Bin, Call, Num, StateIR, SubsystemIR, Var
    sub = SubsystemIR("P", None, {}, (StateIR("p", "-1", "1"),), {"p": Call("atan", (Var("P", "p"),))})
    pr = TorchPrinter(sub)
    assert pr.print(Call("atan", (Bin("*", Num("2"), Var("P", "p")),))) == "torch.atan(2 * p)"
    assert pr.print(Call("atan", (Num("2"),))) == "math.atan(2)"


# ------------------------------------------------------------------ derivatives
@pytest.mark.parametrize("name", functions.names())
def test_table_derivative_is_sympys(name):
    build = functions.sympy_functions()[name]
    x = sp.Symbol("x", real=True)
    mine, theirs = functions.get(name).derivative(sp, x), sp.diff(build(x), x)
    assert sp.simplify(mine - theirs) == 0, (name, mine, theirs)
    # also off the simplifier: equal at sample points
    for v in (sp.Rational(1, 3), sp.Rational(7, 5), sp.Rational(-2, 3)):
        if name in ("log", "sqrt") and v <= 0:
            continue
        assert abs(sp.N(mine.subs(x, v) - theirs.subs(x, v), 30)) < 1e-25


# ------------------------------------------------------------------ SMT-LIB, per dialect
def _one_function_obligation(name):
    from cvnl_lang.compiler.obligation import Obligation
    x = sp.Symbol("S1.x", real=True)
    arg = x + 2 if name in ("log", "sqrt") else x
    goal = functions.sympy_functions()[name](arg)
    return Obligation(f"t.{name}", "local", (x,), {x: (Fraction(-1), Fraction(1))}, (), goal, Fraction(10))


@pytest.mark.parametrize("name", functions.names())
def test_printer_writes_the_table_spelling(name):
    from cvnl_lang.compiler.backends.smtlib.emit import obligation_to_smt
    row = functions.get(name)
    ob = _one_function_obligation(name)
    for dialect in functions.SMT_DIALECTS:
        text = obligation_to_smt(ob, dialect, with_source=False)
        spec = row.smt[dialect]
        if isinstance(spec, str):
            assert f"({spec} " in text and f"(declare-fun {name} " not in text and "; uninterpreted" not in text
        elif isinstance(spec, functions.Defined):
            assert spec.text in text and f"({spec.macro} " in text
        else:
            assert f"(declare-fun {name} (Real) Real)" in text and f"; uninterpreted: {name}" in text
            assert row.smt_reason[dialect]


def test_atan_spellings():
    from cvnl_lang.compiler.backends.smtlib.emit import obligation_to_smt
    ob = _one_function_obligation("atan")
    dre, z3t, cvc = (obligation_to_smt(ob, d, with_source=False) for d in ("dreal", "z3", "cvc5"))
    body = "\n".join(line for line in dre.splitlines() if not line.startswith(";"))
    assert "(arctan S1.x)" in body and "atan" not in body.replace("arctan", "")
    assert "(arctan S1.x)" in cvc and "declare-fun arctan" not in cvc
    assert "(atan S1.x)" in z3t and "(declare-fun atan (Real) Real)" in z3t and "; uninterpreted: atan" in z3t


def test_solvers_read_the_atan_files(tmp_path):
    """cvc5 reads `arctan` under (set-logic ALL), z3 reads the declared `atan`: neither reports an
    error, and atan(x) > 10 on [-1, 1] is never refuted."""
    from cvnl_lang.compiler.backends.smtlib.emit import obligation_to_smt
    from cvnl_lang.verify.runners.answer import ERROR, REFUTED
    from cvnl_lang.verify.runners.bindings import Cvc5Runner, Z3Runner
    ob = _one_function_obligation("atan")
    ran = 0
    for runner in (Cvc5Runner(), Z3Runner()):
        if not runner.available():
            continue
        p = tmp_path / f"{runner.name}.smt2"
        p.write_text(obligation_to_smt(ob, runner.dialect))
        ans = runner.run(p, timeout=10)
        assert ans.kind not in (ERROR, REFUTED), (runner.name, ans)
        ran += 1
    if not ran:
        pytest.skip("neither cvc5 nor z3 is installed")
