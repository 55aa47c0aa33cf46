"""smt/manifest.json and the per-answer SMT-LIB files: each file states exactly what the verifier
decided (cross-checked with z3 where installed), and a statement made false by a hair is refuted."""
from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import pytest

from cvnl_lang.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("manifest") / "toy2"
    assert main(["verify", str(ROOT / "examples/toy/toy2.net"), "-o", str(out), "--no-plots", "--jobs", "1"]) == 0
    return out


def test_manifest_covers_every_answer_with_a_file_per_dialect(toy_run):
    manifest = json.loads((toy_run / "smt" / "manifest.json").read_text())
    cert = json.loads((toy_run / "certificate.json").read_text())
    rows = manifest["obligations"]
    assert [(r["id"], r["key"]) for r in rows] == [(o["id"], o["key"]) for o in cert["obligations"]]
    for r in rows:
        assert set(r["files"]) | set(r["reasons"]) == {"dreal", "z3", "cvc5"}
        for path in r["files"].values():
            text = (toy_run / path).read_text()
            assert text.startswith(f"; cvnl obligation {r['id']}\n")
            assert "(check-sat)" in text


def test_a_bounded_answer_states_goal_below_its_certified_bound(toy_run):
    from cvnl_lang.compiler.backends.smtlib.numerals import real_literal
    manifest = json.loads((toy_run / "smt" / "manifest.json").read_text())
    cert = {(o["id"], o["key"]): o for o in json.loads((toy_run / "certificate.json").read_text())["obligations"]}
    bounded = [r for r in manifest["obligations"] if r["answer"] == "BOUNDED"]
    assert bounded
    for r in bounded:
        bound = Fraction(cert[(r["id"], r["key"])]["bound"])
        text = (toy_run / r["files"]["dreal"]).read_text()
        assert text.rstrip().splitlines()[-3].endswith(f"{real_literal(bound)}))"), r["id"]


def _z3_or_skip():
    from cvnl_lang.verify.runners import get_runner
    z3 = get_runner("z3")
    if not z3.available():
        pytest.skip("z3 is not installed")
    return z3


@pytest.mark.slow
def test_z3_finds_no_counterexample_to_any_decided_statement(toy_run):
    from cvnl_lang.verify.runners import PROVED, REFUTED
    z3 = _z3_or_skip()
    files = sorted((toy_run / "smt" / "z3").glob("*.smt2"))
    answers = [z3.run(f, 20.0).kind for f in files]
    assert REFUTED not in answers
    assert answers.count(PROVED) >= len(files) // 2, answers


def test_a_statement_false_by_a_hair_is_refuted_by_z3(toy_run, tmp_path):
    """The certified lower bound of a sup is attained at a point: a bound just below it is false."""
    from cvnl_lang.compiler.backends.smtlib.numerals import real_literal
    from cvnl_lang.verify.runners import PROVED, REFUTED
    z3 = _z3_or_skip()
    manifest = json.loads((toy_run / "smt" / "manifest.json").read_text())
    cert = {(o["id"], o["key"]): o for o in json.loads((toy_run / "certificate.json").read_text())["obligations"]}
    row = next(r for r in manifest["obligations"] if r["answer"] == "BOUNDED"
               and cert[(r["id"], r["key"])]["lower"] is not None and r["id"].startswith("local."))
    entry = cert[(row["id"], row["key"])]
    upper, lower = Fraction(entry["bound"]), Fraction(entry["lower"])
    text = (toy_run / row["files"]["z3"]).read_text()
    false_bound = lower - Fraction(1, 10 ** 12) * max(1, abs(lower))
    tampered = tmp_path / "tampered.smt2"
    tampered.write_text(text.replace(f"{real_literal(upper)}))", f"{real_literal(false_bound)}))"))
    assert tampered.read_text() != text
    assert z3.run(toy_run / row["files"]["z3"], 20.0).kind == PROVED
    assert z3.run(tampered, 20.0).kind == REFUTED


@pytest.mark.slow
def test_check_smt_on_the_manifest_folder(toy_run, capsys):
    _z3_or_skip()
    assert main(["check-smt", str(toy_run / "smt"), "--solver", "z3", "--timeout", "20"]) == 0
    assert "proved" in capsys.readouterr().out


@pytest.mark.slow
def test_the_certificate_lists_answers_in_the_same_order_under_any_hash_seed(tmp_path):
    """certificate.json (and so the manifest) does not depend on Python's string hashing: a neural
    region rests on answers of two candidate kinds, listed in a fixed order."""
    import os
    import subprocess
    import sys
    data = ROOT / "tests" / "data" / "toyn"
    orders = []
    for seed in ("1", "5"):  # seeds under which a set of the two kind names iterates in opposite orders
        out = tmp_path / f"seed{seed}"
        env = {**os.environ, "PYTHONHASHSEED": seed}
        subprocess.run([sys.executable, "-m", "cvnl_lang.cli", "verify", str(data / "toyn.net"), "-o", str(out),
                        "--weights", str(data), "--no-plots", "--jobs", "1"], check=True, env=env,
                       capture_output=True)
        cert = json.loads((out / "certificate.json").read_text())
        assert {r["candidate"] for r in cert["region"].values()} == {"neural"}
        orders.append([(o["id"], o["key"]) for o in cert["obligations"]])
    assert orders[0] == orders[1]
