"""The re-check spread over worker processes across certificates (arb/recheck.py
``recheck_certificates``, check/answers.py ``recheck_used``): with jobs = 2 and leaves in many small
chunks, every certificate gets the verdict and the failures, in the same order, that the one-process
re-check gives it; a false claim is found wherever its failing leaf lies; answers are reported in
the certificate's order. The cases are a 3-D polynomial and a 2-D network (no Van der Pol)."""
from __future__ import annotations

import json
from fractions import Fraction as F

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.compiler.obligation import Constraint
from cvnl_lang.verify.arb import recheck as arb_recheck
from cvnl_lang.verify.arb.recheck import recheck_certificate, recheck_certificates
from cvnl_lang.verify.arb.serialize import serialize_obligation
from cvnl_lang.verify.bnb_format import encode_array, leaf_boxes, leaf_tests
from cvnl_lang.verify.builtin import sup
from cvnl_lang.verify.check.answers import Answers
from test_verifier_helpers import box_of, obligation, random_mlp

x, y, z = sp.symbols("P.x P.y P.z", real=True)
u, v = sp.symbols("N.u N.v", real=True)


def _frac(q: F) -> str:
    return f"{q.numerator}/{q.denominator}"


@pytest.fixture(scope="module")
def cases():
    """(obligation with its certified bound, sup certificate, sampled sup of the goal) for a 3-D
    polynomial over a ball-like region and a 2-D tanh net over a box."""
    poly = obligation(x * y - z ** 2 + x ** 3 / 2, (x, y, z), box_of((x, y, z), -1, 1), None,
                      (Constraint(x ** 2 + y ** 2 + z ** 2, None, F(3, 2)),), oid="poly.P")
    nf = random_mlp("V_N", (u, v), (6, 6), np.random.default_rng(3))
    net = obligation(nf.applied(), (u, v), box_of((u, v), -1, 1), None, (), {"V_N": nf}, oid="net.N")
    out = []
    for ob in (poly, net):
        s = sup(ob, 2e-2)
        out.append((ob.with_bound(F(s.upper)), json.loads(json.dumps(s.certificate)), s.lower))
    return out


@pytest.fixture
def small_chunks(monkeypatch):
    """Chunks of 4 leaves: every certificate here is split over many worker tasks."""
    monkeypatch.setattr(arb_recheck, "MIN_CHUNK", 4)
    monkeypatch.setattr(arb_recheck, "IN_PROCESS_LEAVES", 0)


def _same(a, b):
    (ok_a, da), (ok_b, db) = a, b
    assert ok_a == ok_b
    # (not "leaves_scalar": which leaves the batch closes depends on the batch they are in)
    for key in ("obligation", "leaves", "failures", "cover"):
        assert da.get(key) == db.get(key), key


def test_genuine_certificates_pass_across_workers_as_in_one_process(cases, small_chunks):
    pairs = [(ob, cert) for ob, cert, _ in cases]
    plan = arb_recheck._plan(*pairs[0])
    assert len(arb_recheck._chunks(plan, 2)) > 4   # the pool really gets many pieces of one certificate
    alone = [recheck_certificate(ob, cert, jobs=1) for ob, cert in pairs]
    spread = list(recheck_certificates(pairs, jobs=2))
    assert all(ok for ok, _ in alone)
    for a, b in zip(alone, spread):
        _same(a, b)
        assert b[1]["leaves"] == len(leaf_tests(pairs[spread.index(b)][1]))


def _alone_and_spread(claims):
    pairs = [(ob.with_bound(claim), {**cert, "bound": _frac(claim)}) for ob, cert, claim in claims]
    alone = [recheck_certificate(ob, cert, jobs=1) for ob, cert in pairs]
    spread = list(recheck_certificates(pairs, jobs=2))
    for a, b in zip(alone, spread):
        assert not a[0] and a[1]["failures"]
        _same(a, b)
    return alone


def test_a_false_claim_fails_with_the_same_failure_wherever_its_leaf_is(cases, small_chunks):
    """A bound just below the goal's sampled sup: some leaf must fail, wherever it is in the leaf list."""
    _, (net, net_cert, net_top) = cases
    _alone_and_spread([(net, net_cert, F(net_top) - F(1, 10**6))])


@pytest.mark.slow
def test_many_failing_leaves_report_the_first_ones_in_order(cases, small_chunks):
    """A bound far below the sampled sup: more failing leaves than are reported; the first five in
    the one-process order are reported, the chunks after them cancelled."""
    (poly, poly_cert, poly_top), _ = cases
    alone = _alone_and_spread([(poly, poly_cert, F(poly_top) - 1)])
    assert len(alone[0][1]["failures"]) == 5   # capped at max_failures, as before


def test_a_certificate_missing_a_leaf_is_rejected_alike(cases, small_chunks):
    ob, cert, _ = cases[1]
    holed = {**cert, "leaves": encode_array(leaf_boxes(cert)[1:]), "tests": encode_array(leaf_tests(cert)[1:])}
    a, b = recheck_certificate(ob, holed, jobs=1), next(recheck_certificates([(ob, holed)], jobs=2))
    assert not a[0] and "bisection tree" in " ".join(a[1]["failures"])
    _same(a, b)


def test_answers_are_reported_in_the_certificates_order_with_the_same_failures(cases, small_chunks):
    entries = []
    for ob, cert, sampled in cases:
        entries.append({"id": ob.id, "answer": "BOUNDED", "bound": _frac(ob.bound),
                        "obligation": serialize_obligation(ob), "certificate": cert})
    net, net_cert, net_top = cases[1]
    claim = F(net_top) - F(1, 10**6)
    entries.insert(1, {"id": "net.false", "answer": "BOUNDED", "bound": _frac(claim),
                       "obligation": serialize_obligation(net.with_bound(claim)),
                       "certificate": {**net_cert, "bound": _frac(claim)}})
    # a reported bound below what the leaves prove: rejected before any leaf is checked
    entries.append({"id": "poly.low", "answer": "BOUNDED", "bound": "0",
                    "obligation": entries[0]["obligation"], "certificate": cases[0][1]})
    entries.append({"id": "no.leaves", "answer": "BOUNDED", "bound": "1",
                    "obligation": serialize_obligation(cases[0][0])})
    results = {}
    for jobs in (1, 2):
        answers = Answers(json.loads(json.dumps(entries)), ".")
        answers.used = {k: f"step{k}" for k in reversed(range(len(entries)))}
        seen = []
        failures = answers.recheck_used(jobs, lambda id_, problem: seen.append((id_, problem)))
        results[jobs] = (failures, seen)
    assert results[1] == results[2]
    failures, seen = results[2]
    assert [i for i, _ in seen] == [e["id"] for e in entries]
    assert [i for i, p in seen if p is None] == [ob.id for ob, _, _ in cases]
    assert [f.split(":")[0] for f in failures] == ["step1", "step3", "step4"]
    assert "fails its test" in failures[0] and "below what its leaves prove" in failures[1]
    assert "leaf certificate is missing" in failures[2]


def test_a_bundle_is_re_checked_item_by_item_alike_with_one_or_two_jobs(cases, small_chunks, tmp_path, capsys):
    from cvnl_lang.cli import main
    from cvnl_lang.verify.arb.bundle import bundle
    net, net_cert, net_top = cases[1]
    claim = F(net_top) - F(1, 10**6)
    data = bundle([(ob, cert) for ob, cert, _ in cases] + [(net.with_bound(claim), {**net_cert, "bound": _frac(claim)})])
    data["items"].insert(1, {"id": "empty"})
    path = tmp_path / "bundle.json"
    path.write_text(json.dumps(data))
    reports = {}
    for jobs in ("1", "2"):
        assert main(["recheck", str(path), "--jobs", jobs, "--json"]) == 1
        # (not "leaves_scalar": which leaves the batch closes depends on the batch they are in)
        reports[jobs] = [{k: v for k, v in r.items() if k != "leaves_scalar"}
                         for r in json.loads(capsys.readouterr().out)]
    assert reports["1"] == reports["2"]
    assert [r["ok"] for r in reports["2"]] == [True, False, True, False]
    assert [r.get("obligation", r.get("id")) for r in reports["2"]] == ["poly.P", "empty", "net.N", "net.N"]


def test_product_certificates_among_others_get_the_same_verdicts(cases, small_chunks):
    """A separable goal's product certificate (its factors' certificates re-checked in one worker)
    beside a bnb one, genuine and with a bound below its own: the one-process verdicts."""
    a1, a2, b1, b2 = sp.symbols("S1.x1 S1.x2 S2.x1 S2.x2", real=True)
    rng = np.random.default_rng(5)
    nf1, nf2 = random_mlp("V_S1", (a1, a2), (4,), rng), random_mlp("V_S2", (b1, b2), (4,), rng)
    region = (Constraint(nf1.applied(), hi=F(1, 2)), Constraint(nf2.applied(), hi=F(1, 2)))
    gain = obligation(sp.Rational(-4, 100) * nf1.gradient()[1] * a1 * b2, (a1, a2, b1, b2),
                      box_of((a1, a2, b1, b2), -2, 2), None, region, {"V_S1": nf1, "V_S2": nf2}, oid="gain.S1.S2")
    s = sup(gain, 1e-2)
    cert = json.loads(json.dumps(s.certificate))
    assert cert["format"] == "cvnl.product/1"
    low = F(s.lower) / 2 if s.lower > 0 else F(s.lower) - 1
    pairs = [(gain.with_bound(F(s.upper)), cert), (cases[0][0], cases[0][1]),
             (gain.with_bound(low), {**cert, "bound": _frac(low)})]
    alone = [recheck_certificate(ob, c, jobs=1) for ob, c in pairs]
    spread = list(recheck_certificates(pairs, jobs=2))
    assert [ok for ok, _ in alone] == [True, True, False]
    for a, b in zip(alone, spread):
        _same(a, b)
    # alone, a product certificate's factors are re-checked with the workers
    _same(alone[0], recheck_certificate(*pairs[0], jobs=2))
