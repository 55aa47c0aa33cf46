"""`cvnlc recheck` checks the claim, not only the leaves: tampered certificates are all rejected.

Two runs of the toy network (a 2-D damped oscillator and a 1-D cubic decay, not Van der Pol):
quadratic candidates only, and neural candidates in Step 3 (nets in tests/data/toyn). Each tamper
edits a copy of a run's certificate.json or cache/ as a forger would, and the checker must name
the step that no longer follows. Argument-level tampers are checked without the (slower) arb
leaf pass; tampers of leaves and reported bounds run the whole re-check.
"""
import copy
import json
import shutil
from fractions import Fraction
from pathlib import Path

import pytest

from cvnl_lang.cli import main
from cvnl_lang.verify.bnb_format import decode_array, encode_array
from cvnl_lang.verify.check import check_certificate, check_run
from marks import fast_first

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

DATA = Path(__file__).parent / "data" / "toyn"


def _toy_run(tmp_path_factory, local_gains: str) -> Path:
    out = tmp_path_factory.mktemp(f"quad_run_{local_gains}")
    text = (EXAMPLES / "toy/toy2.net").read_text()
    model = out / "toy2.net"
    model.write_text(text.replace("verify { steps", f"verify {{ local_gains = {local_gains}; steps"))
    assert main(["verify", str(model), "-o", str(out / "run"), "--no-plots", "--jobs", "1"]) == 0
    cert = json.loads((out / "run" / "certificate.json").read_text())
    assert next(s for s in cert["steps"] if s["name"] == "local")["gain_form"] == local_gains
    return out / "run"


@pytest.fixture(scope="module")
def quad_run(tmp_path_factory):
    """Step 1 with the paper's gain bounds."""
    return _toy_run(tmp_path_factory, "paper")


@pytest.fixture(scope="module")
def weighted_run(tmp_path_factory):
    """Step 1 with the P-weighted gain bounds."""
    return _toy_run(tmp_path_factory, "weighted")


@pytest.fixture(scope="module")
def neural_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("neural_run")
    assert main(["verify", str(DATA / "toyn.net"), "-o", str(out), "--weights", str(DATA), "--no-plots",
                 "--jobs", "1"]) == 0
    cert = json.loads((out / "certificate.json").read_text())
    assert {r["candidate"] for r in cert["region"].values()} == {"neural"}
    return out


def _copy(run, tmp_path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(run, dst)
    return dst


def _frac(x) -> Fraction:
    return Fraction(x)


def _entry(cert, prefix, answer=None):
    return next(o for o in cert["obligations"] if o["id"].startswith(prefix)
                and (answer is None or o["answer"] == answer))


def _chosen(cert, kind):
    return next(s for s in cert["steps"] if s["name"].startswith(f"reach({kind})") and s.get("chosen"))


def _local(cert):
    return next(s for s in cert["steps"] if s["name"] == "local")


# ---------------------------------------------------------------- argument-level tampers
def t_region_level_tripled(c):
    c["region"]["A"]["level"] = str(_frac(c["region"]["A"]["level"]) * 3)


def t_region_level_raised_by_a_hair(c):
    c["region"]["B"]["level"] = str(_frac(c["region"]["B"]["level"]) + Fraction(1, 10 ** 15))


def t_lambda_entry_changed(c):
    lam = _local(c)["Lambda"]
    lam[0][1] = str(_frac(lam[0][1]) / 2)


def t_p_entry_raised(c):
    loc = _local(c)
    loc["p"]["A"] = str(_frac(loc["c"]["A"]))   # still <= c, but Lambda p changes


def t_r_self_lowered(c):
    loc = _local(c)
    loc["r_self"]["B"] = str(_frac(loc["r_self"]["B"]) / 2)


def t_r_pair_lowered(c):
    loc = _local(c)
    loc["r_pair"]["B.A"] = str(_frac(loc["r_pair"]["B.A"]) * Fraction(999, 1000))


def t_lam_min_q_raised(c):
    b = _local(c)["bounds"]["A"]
    b["lam_min_Q"] = str(_frac(b["lam_min_Q"]) * 2)


def t_lam_max_p_lowered(c):
    b = _local(c)["bounds"]["A"]
    b["lam_max_P"] = str(_frac(b["lam_max_P"]) / 2)


def t_local_level_outside_domain(c):
    loc = _local(c)
    loc["c"]["B"] = "3"   # {z^2/2 <= 3} leaves z in [-1, 1]


def t_gain_lowered(c):
    step = _chosen(c, "quadratic")
    key = next(iter(step["gains"][0]))
    step["gains"][0][key] = str(_frac(step["gains"][0][key]) / 2)


def t_chain_iteration_removed(c):
    step = _chosen(c, "quadratic")
    step["iterations"] = step["iterations"][:1]
    step["source_boxes"] = []


def t_chain_start_raised(c):
    step = _chosen(c, "quadratic")
    step["iterations"][0]["A"] = str(_frac(step["iterations"][0]["A"]) * 2)
    step["levels"]["A"] = step["iterations"][0]["A"]
    c["region"]["A"]["level"] = step["levels"]["A"]


def t_source_box_shrunk(c):
    step = _chosen(c, "quadratic")
    box = step["source_boxes"][0]["B"]
    state = next(iter(box))
    lo, hi = box[state]
    box[state] = [str(_frac(lo) / 2), str(_frac(hi) / 2)]


def t_obligations_swapped_between_subsystems(c):
    a = next(o for o in c["obligations"] if o["id"] in ("reach_band.A", "reach_direct.A"))
    b = next(o for o in c["obligations"] if o["id"] in ("reach_band.B", "reach_direct.B"))
    a["obligation"], b["obligation"] = b["obligation"], a["obligation"]


def t_answer_removed(c):
    c["obligations"] = [o for o in c["obligations"] if o["id"] != "local.A"]


def t_answer_made_unknown(c):
    _entry(c, "local.B")["answer"] = "UNKNOWN"


def t_quadratic_P_changed(c):
    P = c["candidates"]["quadratic"]["A"]["P"]
    P[0][0] = str(_frac(P[0][0]) * 2)
    c["region"]["A"]["P"] = P


def t_region_candidate_differs(c):
    c["region"]["A"]["P"] = [["1", "0"], ["0", "1"]]


def t_dynamics_changed(c):
    eq = c["model"]["subsystems"][1]["equations"]["z"]
    c["model"]["subsystems"][1]["equations"]["z"] = {"op": "+", "args": [eq, {"var": ["B", "z"]}]}


def t_coupling_added(c):
    c["model"]["couplings"].append(dict(c["model"]["couplings"][0], expr={"num": "1"}))


def t_margin_changed(c):
    c["model"]["strategy"]["margin"] = "1e-9"


def t_box_of_an_obligation_shrunk(c):
    e = _entry(c, "local.A")
    for v in e["obligation"]["box"].values():
        v[0], v[1] = "-1/1000", "1/1000"


def t_isolated_outer_raised(c):
    iso = c["isolated"]["quadratic"]["A"]
    iso["outer"] = str(_frac(iso["outer"]) * 2)


def t_result_claimed_for_unknown(c):
    c["steps"] = [s for s in c["steps"] if s["name"] != "local"]


ARGUMENT_TAMPERS = [t_region_level_tripled, t_region_level_raised_by_a_hair, t_lambda_entry_changed,
                    t_p_entry_raised, t_r_self_lowered, t_r_pair_lowered, t_lam_min_q_raised, t_lam_max_p_lowered,
                    t_local_level_outside_domain, t_gain_lowered, t_chain_iteration_removed, t_chain_start_raised,
                    t_source_box_shrunk, t_obligations_swapped_between_subsystems, t_answer_removed,
                    t_answer_made_unknown, t_quadratic_P_changed, t_region_candidate_differs, t_dynamics_changed,
                    t_coupling_added, t_margin_changed, t_box_of_an_obligation_shrunk, t_isolated_outer_raised,
                    t_result_claimed_for_unknown]


def test_the_untampered_quadratic_certificate_is_re_derived(quad_run):
    assert main(["recheck", str(quad_run), "--jobs", "1"]) == 0
    report = check_run(str(quad_run))
    assert report.ok and report.failure is None
    assert report.answers_used == report.answers_listed
    assert any("Step 1" in c for c in report.conclusions)


@pytest.mark.parametrize("tamper", fast_first(ARGUMENT_TAMPERS, 4, ids=lambda f: f.__name__[2:]))
def test_a_tampered_claim_is_rejected(quad_run, tamper):
    cert = json.loads((quad_run / "certificate.json").read_text())
    assert check_certificate(copy.deepcopy(cert), str(quad_run), leaves=False).ok   # the original passes
    tamper(cert)
    report = check_certificate(cert, str(quad_run), leaves=False)
    assert not report.ok
    assert report.failure


def test_recheck_exits_1_naming_the_step(quad_run, tmp_path, capsys):
    run = _copy(quad_run, tmp_path)
    cert = json.loads((run / "certificate.json").read_text())
    t_region_level_tripled(cert)
    (run / "certificate.json").write_text(json.dumps(cert))
    assert main(["recheck", str(run), "--jobs", "1"]) == 1
    assert "REJECTED at region" in capsys.readouterr().out


def t_decay_raised(c):
    loc = _local(c)
    loc["decay"]["A"] = str(_frac(loc["decay"]["A"]) * Fraction(11, 10))


def t_p_w_not_the_root_of_p(c):
    loc = _local(c)
    loc["p_w"]["B"] = str(_frac(loc["p_w"]["B"]) * Fraction(101, 100))


def t_own_gain_lowered(c):
    loc = _local(c)
    key = max(loc["r_own"], key=lambda k: _frac(loc["r_own"][k]))
    loc["r_own"][key] = str(_frac(loc["r_own"][key]) / 2)


def t_weighted_rho_lowered(c):
    loc = _local(c)
    loc["r_self"]["A"] = str(_frac(loc["r_self"]["A"]) / 2)


def t_form_relabelled(c):
    _local(c)["gain_form"] = "paper"


WEIGHTED_TAMPERS = [t_decay_raised, t_p_w_not_the_root_of_p, t_own_gain_lowered, t_weighted_rho_lowered,
                    t_form_relabelled, t_region_level_tripled, t_lambda_entry_changed, t_r_pair_lowered]


@pytest.mark.slow
def test_the_untampered_weighted_certificate_is_re_derived(weighted_run):
    report = check_run(str(weighted_run), jobs=1)
    assert report.ok, report.failure
    assert any("weighted" in c for c in report.conclusions)


@pytest.mark.slow
@pytest.mark.parametrize("tamper", WEIGHTED_TAMPERS, ids=lambda f: f.__name__[2:])
def test_a_tampered_weighted_claim_is_rejected(weighted_run, tamper):
    cert = json.loads((weighted_run / "certificate.json").read_text())
    assert check_certificate(copy.deepcopy(cert), str(weighted_run), leaves=False).ok
    tamper(cert)
    assert not check_certificate(cert, str(weighted_run), leaves=False).ok


# ---------------------------------------------------------------- tampers the leaf pass must catch
def _cache_entry(run, entry):
    path = run / entry["certificate_file"]
    return path, json.loads(path.read_text())


def test_a_reported_bound_lowered_below_its_leaves_is_rejected(quad_run, tmp_path):
    run = _copy(quad_run, tmp_path)
    cert = json.loads((run / "certificate.json").read_text())
    e = _entry(cert, "gain.", "BOUNDED")
    e["bound"] = str(_frac(e["bound"]) * Fraction(999, 1000))
    step = _chosen(cert, "quadratic")
    for gains in step["gains"]:   # the listed gain follows the forged bound, so the argument holds
        key = e["id"][len("gain."):]
        if key in gains and _frac(gains[key]) > _frac(e["bound"]):
            gains[key] = e["bound"]
    report = check_certificate(cert, str(run), jobs=1)
    assert not report.ok and "below what its leaves prove" in report.failure


def test_a_leaf_certificate_bound_lowered_is_rejected(quad_run, tmp_path):
    run = _copy(quad_run, tmp_path)
    cert = json.loads((run / "certificate.json").read_text())
    e = _entry(cert, "local_gain.", "BOUNDED")
    path, stored = _cache_entry(run, e)
    stored["certificate"]["bound"] = str(_frac(stored["certificate"]["bound"]) / 4)
    path.write_text(json.dumps(stored))
    assert not check_run(str(run), jobs=1).ok


@pytest.mark.parametrize("how", ["widened", "dropped"])
def test_a_leaf_box_widened_or_dropped_is_rejected(quad_run, tmp_path, how):
    run = _copy(quad_run, tmp_path)
    cert = json.loads((run / "certificate.json").read_text())
    e = max((o for o in cert["obligations"] if o.get("certificate_file")), key=lambda o: o["leaves"])
    path, stored = _cache_entry(run, e)
    leaves = decode_array(stored["certificate"]["leaves"]).copy()
    tests = decode_array(stored["certificate"]["tests"]).copy()
    assert leaves.shape[0] > 1
    if how == "widened":
        leaves[0, 1] = leaves[0, 1] + (leaves[0, 1] - leaves[0, 0])
    else:
        leaves, tests = leaves[1:], tests[1:]
    stored["certificate"]["leaves"] = encode_array(leaves)
    stored["certificate"]["tests"] = encode_array(tests)
    path.write_text(json.dumps(stored))
    report = check_run(str(run), jobs=1)
    assert not report.ok and report.failure.startswith("leaves")


def test_a_missing_cache_file_is_rejected(quad_run, tmp_path):
    run = _copy(quad_run, tmp_path)
    cert = json.loads((run / "certificate.json").read_text())
    (run / _entry(cert, "reach_").get("certificate_file")).unlink()
    report = check_run(str(run), jobs=1)
    assert not report.ok and "missing" in report.failure


def test_garbage_is_rejected_without_a_traceback(tmp_path, capsys):
    (tmp_path / "certificate.json").write_text('{"cvnl_certificate": 1, "result": "certified", "region": 7}')
    assert main(["recheck", str(tmp_path)]) == 1
    assert "Traceback" not in capsys.readouterr().out


# ---------------------------------------------------------------- neural candidates (Step 3)
def t_network_weight_changed(c):
    net = c["candidates"]["neural"]["A"]["network"]
    net["layers"][0]["W"][0][0] = net["layers"][0]["W"][0][0] * (1 + 2 ** -40)
    c["region"]["A"]["network"] = net


def t_region_network_differs(c):
    c["region"]["B"]["network"]["layers"][-1]["b"][0] += 1e-9


def t_neural_target_raised(c):
    step = _chosen(c, "neural")
    step["target"]["A"] = str(_frac(step["target"]["A"]) * 10)


def t_neural_srcbox_answer_dropped(c):
    c["obligations"] = [o for o in c["obligations"] if not o["id"].startswith("srcbox.neural.A")]


def t_neural_boxcap_answer_dropped(c):
    c["obligations"] = [o for o in c["obligations"] if not o["id"].startswith("boxcap.neural.B")]


NEURAL_TAMPERS = [t_network_weight_changed, t_region_network_differs, t_neural_target_raised,
                  t_neural_srcbox_answer_dropped, t_neural_boxcap_answer_dropped, t_region_level_tripled]


@pytest.mark.slow
@pytest.mark.parametrize("tamper", NEURAL_TAMPERS, ids=lambda f: f.__name__[2:])
def test_a_tampered_neural_claim_is_rejected(neural_run, tamper):
    cert = json.loads((neural_run / "certificate.json").read_text())
    assert check_certificate(copy.deepcopy(cert), str(neural_run), leaves=False).ok
    tamper(cert)
    assert not check_certificate(cert, str(neural_run), leaves=False).ok


@pytest.mark.slow
def test_the_untampered_neural_certificate_is_re_derived(neural_run):
    report = check_run(str(neural_run), jobs=2)
    assert report.ok, report.failure
    assert any("reach(neural)" in c for c in report.conclusions)
