"""Holes of the arb re-check for hand-made certificates and obligations, each closed: every case
below is rejected now; its comment says what the re-check did with it before (most were accepted
or mis-read).
Also the ledger's obligation digest: fields that printed or packed alike now key apart."""
from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from dataclasses import replace
from fractions import Fraction as F
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
import torch

from cvnl_lang.compiler.obligation import Constraint, NeuralFunction
from cvnl_lang.verify.arb import SerialisationError, deserialize_obligation, recheck_certificate, serialize_obligation
from cvnl_lang.verify.arb.evaluate import BoxEvaluator
from cvnl_lang.verify.bnb_format import encode_array
from cvnl_lang.verify.builtin import prove, sup
from cvnl_lang.verify.answers.ledger import obligation_key
from test_verifier_helpers import box_of, mlp_value_grad, obligation, random_mlp

x, y = sp.symbols("S1.x1 S1.x2", real=True)


def one_leaf_certificate(ob, bound) -> dict:
    """The smallest certificate: the obligation's box as its only leaf, a goal test."""
    root = [[float(ob.box[v][0]), float(ob.box[v][1])] for v in ob.variables]
    return {"format": "cvnl.bnb/2", "obligation": ob.id, "variables": [str(v) for v in ob.variables],
            "root": root, "bound": f"{F(bound).numerator}/{F(bound).denominator}",
            "leaves": encode_array(np.array([[b for pair in root for b in pair]])),
            "tests": encode_array(np.array([0], dtype=np.int32))}


@pytest.fixture(scope="module")
def net():
    return random_mlp("V_S1", (x, y), (6, 6), np.random.default_rng(4))


@pytest.fixture(scope="module")
def neural_case(net):
    ob = obligation(-net.applied(), (x, y), box_of((x, y), -1, 1), None,
                    (Constraint(x ** 2 + y ** 2, lo=F(1, 4)),), {"V_S1": net}, oid="incl.S1")
    s = sup(ob, 1e-3)
    ob = ob.with_bound(F(s.upper))
    r = prove(ob)
    assert r.status == "PROVED" and recheck_certificate(ob, r.certificate)[0]
    return ob, r.certificate


# ---- product certificates: a factor range without its certificate ------------------------------

def test_product_factor_without_its_certificate_is_rejected():
    """sup x1 (y1 + y2) over x1 in [-1, 1], y in [-1/2, 1/4]^2 is 3/4, at x1 = -1. A product
    certificate claiming "x1 >= 0" with no certificate behind it has vertex maximum 1/2: before,
    the re-check skipped the missing certificate and accepted the false bound 1/2."""
    x1, y1, y2 = sp.symbols("S1.x1 S2.x1 S2.x2", real=True)
    box = {x1: (F(-1), F(1)), y1: (F(-1, 2), F(1, 4)), y2: (F(-1, 2), F(1, 4))}
    ob = obligation(x1 * (y1 + y2), (x1, y1, y2), box, None, (), oid="gain.S1.S2")
    s = sup(ob, 1e-6)
    cert = json.loads(json.dumps(s.certificate))
    assert cert["format"] == "cvnl.product/1"
    assert recheck_certificate(ob.with_bound(F(s.upper)), cert)[0]
    k = next(i for i, fc in enumerate(cert["factors"]) if fc["variables"] == ["S1.x1"])
    for missing in (None, "none"):
        bad = copy.deepcopy(cert)
        bad["factors"][k]["inf_certificate"] = missing
        bad["factors"][k]["lower"] = "0/1"
        bad["bound"] = "1/2"
        ok, details = recheck_certificate(ob.with_bound(F(1, 2)), bad)
        assert not ok and any("no inf_certificate" in m for m in details["failures"])
    bad = copy.deepcopy(cert)   # the true claim, one certificate short: rejected as well
    bad["factors"][k]["sup_certificate"] = None
    assert not recheck_certificate(ob.with_bound(F(s.upper)), bad)[0]


# ---- derivatives the evaluator cannot give a meaning to --------------------------------------------

def test_derivative_along_a_scaled_argument_is_rejected(net):
    """d/dx V(2x, y) = 2 dV/da(2x, y) takes positive values on the box, so "<= 0" is false. Before,
    the evaluator found x among V's arguments nowhere (the argument is 2x) and read the
    derivative as 0: a one-leaf certificate of the false bound 0 passed."""
    goal = sp.Derivative(sp.Function("V_S1")(2 * x, y), x)
    ob = obligation(goal, (x, y), box_of((x, y), -1, 1), 0, (), {"V_S1": net}, oid="bad.S1")
    axis = torch.linspace(-1, 1, 41, dtype=torch.float64)
    pts = torch.cartesian_prod(axis, axis)
    _, g = mlp_value_grad(net, torch.stack([2 * pts[:, 0], pts[:, 1]], 1))
    assert (2 * g[:, 0]).max() > 0           # the claim is false
    ok, details = recheck_certificate(ob, one_leaf_certificate(ob, 0))
    assert not ok and any("plain-symbol" in m for m in details["failures"])
    with pytest.raises(ValueError):
        BoxEvaluator((x, y), [-1, -1], [1, 1], {"V_S1": net}).eval(goal)


@pytest.mark.parametrize("goal", [
    sp.Derivative(sp.Function("V_S1")(x, x), x),      # before: read as dV/da(x, x) alone (half the chain rule)
    sp.Derivative(sp.Function("V_S1")(x, y), sp.Symbol("S9.x1", real=True)),   # before: read as 0
    sp.Derivative(sp.Function("V_S1")(x, y), x, 2),   # second order: rejected before and now
])
def test_other_meaningless_derivatives_are_rejected(net, goal):
    ob = obligation(goal, (x, y), box_of((x, y), -1, 1), 100, (), {"V_S1": net}, oid="bad.S1")
    ok, details = recheck_certificate(ob, one_leaf_certificate(ob, 100))
    assert not ok and details["failures"]


# ---- networks that do not chain, or are not what the evaluator computes -----------------------------

@pytest.mark.parametrize("how", ["long_bias", "two_outputs", "sigmoid", "three_inputs"])
def test_malformed_network_fails_the_recheck(neural_case, how):
    """Before, a 7-entry bias of a 6-row layer was read by slicing that dropped the extra entry, and
    a sigmoid network was evaluated as tanh: the genuine certificate passed for both. Two output
    rows or a third input failed only by an index or size error deep in the evaluation. Now the
    shape and activation checks reject all four before any evaluation."""
    ob, cert = neural_case
    nf = ob.functions["V_S1"]
    layers = [(W.copy(), b.copy()) for W, b in nf.layers]
    inputs, activation = nf.inputs, nf.activation
    if how == "long_bias":
        layers[0] = (layers[0][0], np.append(layers[0][1], 5.0))
    elif how == "two_outputs":
        W, b = layers[-1]
        layers[-1] = (np.vstack([W, W]), np.append(b, b))
    elif how == "sigmoid":
        activation = "sigmoid"
    elif how == "three_inputs":
        W, b = layers[0]
        layers[0] = (np.hstack([W, W[:, :1]]), b)
        inputs = inputs + (sp.Symbol("S1.x3", real=True),)
    bad = replace(ob, functions={"V_S1": NeuralFunction("V_S1", inputs, tuple(layers), activation)})
    ok, details = recheck_certificate(bad, cert)
    assert not ok and details["failures"]


# ---- the deserialiser ---------------------------------------------------------------------------------

def _serialised_with_derivative(net):
    ob = obligation(sp.Derivative(net.applied(), y) * x, (x, y), box_of((x, y), -1, 1), 1, (),
                    {"V_S1": net}, oid="lie.S1")
    return serialize_obligation(ob)


def _tamper_serialised(d, how):
    d = copy.deepcopy(d)
    nodes = d["goal"]["nodes"]
    k = next(i for i, n in enumerate(nodes) if n[0] == "deriv")
    sx, sy = (next(i for i, n in enumerate(nodes) if n == ["sym", name]) for name in ("S1.x1", "S1.x2"))
    layers = d["functions"]["V_S1"]["layers"]

    def new_root(node):
        nodes.append(node)
        d["goal"]["root"] = len(nodes) - 1

    if how == "deriv_index_negative":       # before: args[-1], the last argument, silently
        nodes[k][3] = -1
    elif how == "deriv_index_past_end":     # before: an IndexError, rejected by accident
        nodes[k][3] = 2
    elif how == "deriv_index_bool":         # before: True read as 1
        nodes[k][3] = True
    elif how == "deriv_repeated_argument":  # before: d V(x, x) / dx read as one partial
        new_root(["deriv", "V_S1", [sx, sx], 0])
    elif how == "deriv_non_symbol_argument":  # before: rejected by sympy, not by the reader
        nodes.append(["num", "2/1"])
        nodes.append(["mul", len(nodes) - 1, sx])
        new_root(["deriv", "V_S1", [len(nodes) - 1, sy], 0])
    elif how == "apply_undeclared":         # before: rebuilt; a KeyError only when evaluated
        new_root(["apply", "W_S9", sx, sy])
    elif how == "apply_wrong_arity":        # before: an arb_mat size error only when evaluated
        new_root(["apply", "V_S1", sx, sy, sx])
    elif how == "deriv_wrong_arity":        # before: accepted; a size error when evaluated
        new_root(["deriv", "V_S1", [sx], 0])
    elif how == "node_extra_item":          # before: the extra item was ignored
        nodes[sx].append("extra")
    elif how == "foreign_symbol":           # before: accepted; a KeyError when evaluated
        nodes[sx][1] = "S7.x1"
    elif how == "layers_do_not_chain":      # before: accepted; a size error when evaluated
        layers[1]["W"] = [row[:-1] for row in layers[1]["W"]]
    elif how == "bias_too_long":            # before: the extra entry ignored
        layers[0]["b"].append(1.0)
    elif how == "two_outputs":              # before: accepted; an index error when evaluated
        layers[-1]["W"].append(layers[-1]["W"][0])
        layers[-1]["b"].append(0.0)
    elif how == "input_count":              # before: accepted (inputs never compared with W_0)
        d["functions"]["V_S1"]["inputs"].append("S1.x3")
    elif how == "ragged_weights":           # before: rejected by numpy
        layers[0]["W"][0] = layers[0]["W"][0][:1]
    elif how == "duplicate_variables":      # before: accepted, one symbol twice
        d["variables"] = [d["variables"][0], d["variables"][0]]
    return d


@pytest.mark.parametrize("how", ["deriv_index_negative", "deriv_index_past_end", "deriv_index_bool",
                                 "deriv_repeated_argument", "deriv_non_symbol_argument", "apply_undeclared",
                                 "apply_wrong_arity", "deriv_wrong_arity", "node_extra_item", "foreign_symbol",
                                 "layers_do_not_chain",
                                 "bias_too_long", "two_outputs", "input_count", "ragged_weights",
                                 "duplicate_variables"])
def test_malformed_serialisations_are_rejected(net, how):
    good = _serialised_with_derivative(net)
    assert deserialize_obligation(json.loads(json.dumps(good))).goal == sp.Derivative(net.applied(), y) * x
    with pytest.raises(SerialisationError):
        deserialize_obligation(json.loads(json.dumps(_tamper_serialised(good, how))))


# ---- the obligation digest ------------------------------------------------------------------------------

def _keyed(layers, goal=None):
    nf = NeuralFunction("V_S1", (x, y), tuple(layers))
    return obligation(goal if goal is not None else nf.applied(), (x, y), box_of((x, y), -1, 1), 1, (),
                      {"V_S1": nf}, oid="k.S1")


def test_obligation_key_tells_apart_what_packed_alike():
    """Before, the digest hashed str(expr) and the weights' raw bytes back to back: each pair
    below got one key (and shared one cache file)."""
    rng = np.random.default_rng(0)
    W6, b2 = rng.normal(size=6), rng.normal(size=2)
    last = (np.ones((1, 2)), np.zeros(1))
    same_bytes = [(W6.reshape(2, 3), b2), (W6.reshape(3, 2), b2)]      # 2x3 vs 3x2, same bytes
    assert W6.reshape(2, 3).tobytes() == W6.reshape(3, 2).tobytes()
    assert obligation_key(_keyed([same_bytes[0], last])) != obligation_key(_keyed([same_bytes[1], last]))
    flat = np.concatenate([W6, b2])                                        # bytes moved from W to b
    a = [(flat[:6].reshape(2, 3), flat[6:]), last]
    b = [(flat[:4].reshape(2, 2), flat[4:]), last]
    assert obligation_key(_keyed(a)) != obligation_key(_keyed(b))
    as_ints = [(W6.reshape(2, 3).view(np.int64), b2), last]                # same bytes, other dtype
    assert obligation_key(_keyed(a)) != obligation_key(_keyed(as_ints))
    g1 = sp.Float(0.1) * x                                                  # both print as 0.1*S1.x1
    g2 = sp.Float(0.1 + 2 ** -56) * x
    assert str(g1) == str(g2) and g1 != g2
    assert obligation_key(_keyed(a, g1)) != obligation_key(_keyed(a, g2))
    s1, s2 = sp.Symbol("S1.x1"), sp.Symbol("S1.x1", positive=True)       # print alike, differ
    assert obligation_key(_keyed(a, s1 * x)) != obligation_key(_keyed(a, s2 * x))
    assert obligation_key(_keyed(a)) == obligation_key(_keyed([(W.copy(), v.copy()) for W, v in a]))


@pytest.mark.slow
def test_obligation_key_is_the_same_in_another_process(neural_case):
    ob, _ = neural_case
    code = ("import json, sys; from cvnl_lang.verify.arb import deserialize_obligation; "
            "from cvnl_lang.verify.answers.ledger import obligation_key; "
            "print(obligation_key(deserialize_obligation(json.load(sys.stdin))))")
    text = json.dumps(serialize_obligation(ob))
    here = obligation_key(deserialize_obligation(json.loads(text)))
    assert here == obligation_key(ob)
    for seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        out = subprocess.run([sys.executable, "-c", code], input=text, capture_output=True, text=True, env=env,
                             cwd=str(Path(__file__).resolve().parents[1]), check=True)
        assert out.stdout.strip() == here
