"""The independent arb re-check: passes on the verifier's certificates, fails on tampered ones;
obligation serialisation round-trips without any parsing; `cvnlc recheck` exit codes."""
from __future__ import annotations

import copy
import json
from fractions import Fraction as F

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.cli import main as cvnlc
from cvnl_lang.compiler.obligation import Constraint
from cvnl_lang.verify.arb import SerialisationError, deserialize_obligation, recheck_certificate, serialize_obligation
from cvnl_lang.verify.arb.bundle import write_bundle
from cvnl_lang.verify.bnb_format import decode_array, encode_array, leaf_boxes, leaf_tests
from cvnl_lang.verify.builtin import prove, sup
from test_verifier_helpers import box_of, obligation, random_mlp
from marks import fast_first

x, y = sp.symbols("S1.x1 S1.x2", real=True)


@pytest.fixture(scope="module")
def neural_case():
    rng = np.random.default_rng(9)
    nf = random_mlp("V_S1", (x, y), (8, 8), rng)
    g = nf.gradient()
    lie = g[0] * (-y) + g[1] * (x - sp.Rational(5, 4) * (1 - x ** 2) * y)
    ob = obligation(lie, (x, y), box_of((x, y), -1, 1), None,
                    (Constraint(nf.applied(), lo=F(-2), hi=F(1, 3)),), {"V_S1": nf}, oid="band.S1")
    s = sup(ob, 1e-3)
    ob = ob.with_bound(F(s.upper))
    r = prove(ob)
    assert r.status == "PROVED"
    return ob, r.certificate


@pytest.fixture(scope="module")
def poly_case():
    ob = obligation(x ** 3 - 2 * x * y + sp.sin(y) / 4, (x, y), box_of((x, y), -1, 1), F(2),
                    (Constraint(x ** 2 + y ** 2, hi=F(3, 4)),), oid="poly")
    r = prove(ob)
    assert r.status == "PROVED"
    return ob, r.certificate


@pytest.mark.parametrize("case", ["neural_case", "poly_case"])
def test_recheck_passes_on_genuine_certificates(case, request):
    ob, cert = request.getfixturevalue(case)
    ok, details = recheck_certificate(ob, cert)
    assert ok, details["failures"]
    assert details["leaves"] == len(leaf_boxes(cert))
    # through JSON and the serialised obligation, as `cvnlc recheck` does
    ob2 = deserialize_obligation(json.loads(json.dumps(serialize_obligation(ob))))
    assert recheck_certificate(ob2, json.loads(json.dumps(cert)))[0]


def test_packed_arrays_round_trip_exactly():
    rng = np.random.default_rng(3)
    boxes = rng.standard_normal((500, 4)) * 10.0 ** rng.integers(-300, 300, (500, 4))
    boxes[0, 0], boxes[1, 1] = np.nextafter(0.0, 1.0), -0.0
    tests = rng.integers(0, 7, 500)
    back = decode_array(json.loads(json.dumps(encode_array(boxes))))
    assert back.dtype == np.float64 and back.tobytes() == boxes.tobytes()  # bit for bit, signed zero included
    assert (decode_array(encode_array(tests)) == tests).all()
    with pytest.raises(ValueError):
        decode_array({**encode_array(tests), "shape": [501]})
    with pytest.raises(ValueError):
        decode_array({**encode_array(tests), "dtype": "|O"})


def test_recheck_reads_format_1_certificates(neural_case):
    """Answer caches written before the packed format (nested JSON lists) still re-check."""
    ob, cert = neural_case
    old = {**cert, "format": "cvnl.bnb/1", "leaves": leaf_boxes(cert).tolist(), "tests": leaf_tests(cert).tolist()}
    assert recheck_certificate(ob, json.loads(json.dumps(old)))[0]
    bad = copy.deepcopy(old)
    bad["leaves"][0][1] += 0.25
    assert not recheck_certificate(ob, bad)[0]

def _tamper(cert, how):
    c = copy.deepcopy(cert)
    leaves, tests = leaf_boxes(c).copy(), leaf_tests(c).copy()
    goal_leaves = np.flatnonzero(tests == 0)
    if how == "drop_leaf":
        leaves, tests = leaves[1:], tests[1:]
    elif how == "widen_leaf":
        leaves[goal_leaves[0], 1] += 0.25
    elif how == "lower_bound":
        b = F(c["bound"])
        c["bound"] = f"{(b - 1).numerator}/{(b - 1).denominator}"
    elif how == "relabel_test":
        tests[goal_leaves[-1]] = 1
    elif how == "shrink_root":
        c["root"][0][0] += 0.5
    elif how == "foreign_leaves":   # leaves of some other tree: the replay must stop quickly
        k = np.arange(len(leaves), dtype=np.float64)
        leaves = np.stack([0.1 * k, 0.1 * k + 1e-9, 0 * k, 0 * k + 1e-9], axis=1)
    elif how == "corrupt_data":     # packed bytes that do not inflate
        c["leaves"]["data"] = c["leaves"]["data"][:40] + "AAAA" + c["leaves"]["data"][44:]
        return c
    elif how == "wrong_shape":      # rows of three numbers for a 2-D box
        leaves = leaves.reshape(-1)[: 3 * (leaves.size // 3)].reshape(-1, 3)
        tests = tests[: leaves.shape[0]]
    c["leaves"], c["tests"] = encode_array(leaves), encode_array(tests)
    return c


@pytest.mark.parametrize("how", fast_first(["drop_leaf", "widen_leaf", "lower_bound", "relabel_test", "shrink_root",
                                            "foreign_leaves", "corrupt_data", "wrong_shape"], 2))
def test_recheck_fails_on_tampered_certificate(neural_case, how):
    ob, cert = neural_case
    bad = _tamper(cert, how)
    if how == "lower_bound":
        ob = ob.with_bound(F(bad["bound"]))
    ok, details = recheck_certificate(ob, bad)
    assert not ok and details["failures"]


@pytest.mark.slow
def test_recheck_fails_on_tampered_weights(neural_case):
    ob, cert = neural_case
    d = serialize_obligation(ob)
    d["functions"]["V_S1"]["layers"][-1]["b"][0] -= 1.0    # V shifts down: region grows, lie unchanged?
    d["functions"]["V_S1"]["layers"][0]["W"][0][0] *= 3.0  # changes grad V . f as well
    ok, _ = recheck_certificate(deserialize_obligation(d), cert)
    assert not ok


def test_serialisation_round_trip_is_exact(neural_case):
    ob, _ = neural_case
    e = sp.sin(x) ** 2 + sp.exp(-y) / 3 + sp.Abs(x - y) + sp.Rational(1, 10) * x + sp.pi * sp.sqrt(x ** 2 + 1)
    ob = ob.__class__(**{**ob.__dict__, "goal": e + ob.goal})
    back = deserialize_obligation(json.loads(json.dumps(serialize_obligation(ob))))
    assert sp.simplify(back.goal - ob.goal) == 0 and back.goal == ob.goal
    assert back.box == ob.box and back.bound == ob.bound
    # a sympy Float is serialised as its exact binary value
    fl = deserialize_obligation(json.loads(json.dumps(serialize_obligation(
        ob.__class__(**{**ob.__dict__, "goal": sp.Float(0.1) * x})))))
    assert fl.goal == sp.Rational(F(0.1).numerator, F(0.1).denominator) * x
    W0 = ob.functions["V_S1"].layers[0][0]
    assert np.array_equal(back.functions["V_S1"].layers[0][0], W0)


@pytest.mark.parametrize("bad", [
    {"format": "cvnl.obligation/1", "id": "x", "kind": "local", "variables": ["a"], "box": {"a": ["0/1", "1/1"]},
     "region": [], "goal": {"nodes": [["call", "__import__('os')"]], "root": 0}, "bound": "1/1"},
    {"format": "cvnl.obligation/1", "id": "x", "kind": "local", "variables": ["a"], "box": {"a": ["0/1", "1/1"]},
     "region": [], "goal": {"nodes": [["sym", "a"], ["add", 0, 7]], "root": 1}, "bound": "1/1"},
    {"format": "cvnl.obligation/1", "id": "x", "kind": "local", "variables": ["a"], "box": {"a": ["0/1", "1/1"]},
     "region": [], "goal": {"nodes": [["num", "1+1"]], "root": 0}, "bound": "1/1"},
])
def test_malformed_serialisations_are_rejected(bad):
    with pytest.raises(SerialisationError):
        deserialize_obligation(bad)


def test_cvnlc_recheck_exit_codes(tmp_path, poly_case, capsys):
    ob, cert = poly_case
    good = tmp_path / "cert.json"
    write_bundle(str(good), [(ob, cert)])
    assert cvnlc(["recheck", str(good)]) == 0
    assert cvnlc(["recheck", "--jobs", "2", str(good)]) == 0
    badc = _tamper(cert, "widen_leaf")
    bad = tmp_path / "bad.json"
    write_bundle(str(bad), [(ob, cert), (ob, badc)])
    assert cvnlc(["recheck", str(bad)]) == 1
    junk = tmp_path / "junk.json"
    junk.write_text("{not json")
    assert cvnlc(["recheck", str(junk)]) == 3
    out = capsys.readouterr()
    assert "REJECTED" in out.out and "E402" in out.err
