"""Identical subsystems share Step-0 answers by renaming (ledger twins): the twin's entries are
renamed copies, the certificate re-checks, and the levels equal those decided separately."""
import json

import pytest

from cvnl_lang.cli import main

pytestmark = pytest.mark.slow

TWINS = """
network twins3 {
  subsystem A {
    state x in [-2, 2]
    state y in [-2, 2]
    der x = y
    der y = -x - y + 0.2 * x^2 * y
  }
  subsystem C {
    state u in [-2, 2]
    state v in [-2, 2]
    der u = v
    der v = -u - v + 0.2 * u^2 * v
  }
  subsystem B {
    state z in [-1, 1]
    der z = -z - z^3
  }
  coupling A <- B: der y += 0.1 * B.z
  coupling C <- B: der v += 0.05 * B.z
  coupling B <- A: der z += 0.05 * (B.z * A.x)

  lyapunov quadratic { Q = identity }
  verify { steps = [local, reach(quadratic)] }
}
"""


def test_identical_subsystems_share_renamed_answers(tmp_path):
    src = tmp_path / "twins3.net"
    src.write_text(TWINS)
    out = tmp_path / "run"
    assert main(["verify", str(src), "-o", str(out), "--search", "uniform", "--no-plots", "--jobs", "1"]) == 0
    rep = json.loads((out / "report.json").read_text())
    cert = json.loads((out / "certificate.json").read_text())
    assert rep["twinned"] >= 2
    iso = cert["isolated"]["quadratic"]
    assert iso["A"] == iso["C"] and iso["A"] != iso["B"]
    by_id = {o["id"]: o for o in cert["obligations"]}
    twinned = [o for o in cert["obligations"] if o["meta"].get("twin_of")]
    assert twinned, "the certificate should rest on renamed answers for C"
    for o in twinned:
        assert ".C" in o["id"] and o["meta"]["twin_of"] == o["id"].replace(".C", ".A")
        twin = by_id[o["meta"]["twin_of"]]
        assert (o["answer"], o["bound"], o["leaves"]) == (twin["answer"], twin["bound"], twin["leaves"])
    # the renamed certificates are checked as certificates of C's own obligations
    assert main(["recheck", str(out)]) == 0


def test_twins_give_the_levels_of_separate_decisions(tmp_path, monkeypatch):
    from cvnl_lang.verify.answers import twins
    real_digest = twins.TwinRegistry.digest
    src = tmp_path / "twins3.net"
    src.write_text(TWINS)
    runs = {}
    for share in (True, False):
        monkeypatch.setattr(twins.TwinRegistry, "digest", real_digest if share else (lambda self, k, ob: None))
        out = tmp_path / f"run_{share}"
        assert main(["verify", str(src), "-o", str(out), "--search", "uniform", "--no-plots", "--jobs", "1"]) == 0
        runs[share] = json.loads((out / "certificate.json").read_text())
    assert json.loads((tmp_path / "run_False" / "report.json").read_text())["twinned"] == 0
    assert runs[True]["isolated"] == runs[False]["isolated"]
    assert runs[True]["region"] == runs[False]["region"]
