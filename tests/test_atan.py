"""atan end to end: a three-subsystem model with arctangent nonlinearities compiles, is certified,
re-checks, and its SMT-LIB files spell atan per dialect; and the built-in verifier never proves a
statement about atan that is false by a tiny amount."""
from __future__ import annotations

import json
import math
from fractions import Fraction as F
from pathlib import Path

import flint
import pytest
import sympy as sp

from cvnl_lang.cli import main
from cvnl_lang.compiler.obligation import Constraint
from cvnl_lang.verify.arb import recheck_certificate
from cvnl_lang.verify.builtin import VerifierOptions, prove
from test_verifier_helpers import box_of, confirm_counterexample, obligation

MODEL = Path(__file__).parent / "data" / "atan" / "atan_net.net"


@pytest.fixture(scope="module")
def atan_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("atan_run")
    rc = main(["verify", str(MODEL), "-o", str(out), "--no-plots"])
    return rc, out


def test_atan_model_compiles(tmp_path):
    assert main(["compile", str(MODEL), "-o", str(tmp_path)]) == 0
    ir = json.loads((tmp_path / "ir.json").read_text())
    assert {s["name"] for s in ir["subsystems"]} == {"P", "O", "R"}
    assert '"atan"' in (tmp_path / "ir.json").read_text()


@pytest.mark.slow   # 3.5-4.5 s: a whole verification; the fast subset keeps under 90 s
def test_atan_model_is_certified_and_rechecks(atan_run):
    rc, out = atan_run
    assert rc == 0
    cert = json.loads((out / "certificate.json").read_text())
    assert cert["result"] == "certified"
    assert set(cert["region"]) == {"P", "O", "R"}
    assert all(o["answer"] in ("BOUNDED", "EMPTY", "PROVED") for o in cert["obligations"])
    assert main(["recheck", str(out)]) == 0


def test_atan_smt_files_per_dialect(atan_run):
    """dReal and cvc5 write arctan; z3, which has no atan in standard SMT-LIB, gets it declared
    uninterpreted (as for sin, exp, tanh), with the header saying that sat is inconclusive."""
    _rc, out = atan_run
    manifest = json.loads((out / "smt" / "manifest.json").read_text())
    with_atan = 0
    for row in manifest["obligations"]:
        if not row["files"]:
            continue
        texts = {d: (out / rel).read_text() for d, rel in row["files"].items()}
        assert set(texts) == {"dreal", "z3", "cvc5"}, row["reasons"]
        bodies = {d: "\n".join(ln for ln in t.splitlines() if not ln.startswith(";")) for d, t in texts.items()}
        if "(arctan " not in bodies["dreal"]:
            assert "atan" not in bodies["cvc5"] and "atan" not in bodies["z3"]
            continue
        with_atan += 1
        assert "(arctan " in bodies["cvc5"] and "declare-fun arctan" not in bodies["cvc5"]
        assert "(atan " not in bodies["dreal"] and "(atan " not in bodies["cvc5"]
        assert "(declare-fun atan (Real) Real)" in bodies["z3"] and "(atan " in bodies["z3"]
        header = [ln for ln in texts["z3"].splitlines() if ln.startswith("; uninterpreted: ")]
        assert header and "atan" in header[0].split() and "inconclusive" in header[0]
        assert "; uninterpreted" not in texts["dreal"] and "; uninterpreted" not in texts["cvc5"]
        assert "atan" in row["notes"]["z3"] and "dreal" not in row.get("notes", {})
    assert with_atan >= 3


# ------------------------------------------------------------------ soundness near tight claims
x, y = sp.symbols("S1.x1 S1.x2", real=True)


def _atan_max_at_one() -> F:
    """A rational within 1e-20 below atan(1) - 1/2 = pi/4 - 1/2 (the max of atan(x) - x/2 on [0, 2])."""
    flint.ctx.prec = 200
    v = flint.arb.pi() / 4 - flint.arb(1) / 2
    return F(v.lower().str(40, radius=False)) - F(1, 10 ** 30)


def test_atan_slightly_false_claims_are_not_proved():
    opts = VerifierOptions(time_limit_s=10)
    # atan(x) <= x - 1e-12 on [0, 1]: false at x = 0 (atan 0 = 0)
    ob = obligation(sp.atan(x) - x, (x,), box_of((x,), 0, 1), -F(1, 10 ** 12), oid="atan_le_x_minus")
    r = prove(ob, opts)
    assert r.status in ("REFUTED", "UNKNOWN"), r.reason
    if r.status == "REFUTED":
        assert confirm_counterexample(ob, r.counterexample)
    # atan(x) - x/2 <= pi/4 - 1/2 - 1e-12 on [0, 2]: false near the interior maximum x = 1
    top = _atan_max_at_one()
    ob = obligation(sp.atan(x) - x / 2, (x,), box_of((x,), 0, 2), top - F(1, 10 ** 12), oid="atan_interior")
    r = prove(ob, opts)
    assert r.status in ("REFUTED", "UNKNOWN"), r.reason
    if r.status == "REFUTED":
        assert confirm_counterexample(ob, r.counterexample)
    # atan(10^6 x) <= atan(10^6) - 1e-12 on [-1, 1], the max at the box's end, next to pi/2
    flint.ctx.prec = 200
    end = F(flint.arb(10 ** 6).atan().lower().str(40, radius=False)) - F(1, 10 ** 30)
    ob = obligation(sp.atan(10 ** 6 * x), (x,), box_of((x,), -1, 1), end - F(1, 10 ** 12), oid="atan_steep")
    r = prove(ob, opts)
    assert r.status in ("REFUTED", "UNKNOWN"), r.reason


def test_atan_true_claims_are_proved_and_recheck():
    opts = VerifierOptions(time_limit_s=10)
    top = _atan_max_at_one()
    cases = [
        obligation(sp.atan(x) - x / 2, (x,), box_of((x,), 0, 2), top + F(1, 10 ** 9), oid="atan_interior"),
        # 2-D, with a region: -y atan(y) - x^2 on the band 1/4 <= x^2 + y^2 <= 4 has its max
        # -atan(1/2)/2 = -0.2318... on the inner circle at x = 0
        obligation(-y * sp.atan(y) - x ** 2, (x, y), box_of((x, y), -2, 2), -F(1, 5), oid="atan_band",
                   region=(Constraint(x ** 2 + y ** 2, lo=F(1, 4), hi=F(4)),)),
        obligation(sp.atan(x) ** 2 + sp.atan(y) ** 2, (x, y), box_of((x, y), -1, 1),
                   F(math.pi ** 2 / 8) + F(1, 10 ** 9), oid="atan_square"),
    ]
    for ob in cases:
        r = prove(ob, opts)
        assert r.status == "PROVED", (ob.id, r.reason)
        ok, details = recheck_certificate(ob, r.certificate)
        assert ok, (ob.id, details["failures"])
    # exactly tight: atan(x) <= x on [0, 1] (equality at 0) may be proved or left unknown, never refuted
    ob = obligation(sp.atan(x) - x, (x,), box_of((x,), 0, 1), 0, oid="atan_le_x")
    r = prove(ob, VerifierOptions(max_boxes=5000, time_limit_s=5))
    assert r.status in ("PROVED", "UNKNOWN"), r.reason
    if r.status == "PROVED":
        assert recheck_certificate(ob, r.certificate)[0]
