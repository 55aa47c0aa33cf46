"""An edit to one subsystem re-verifies only what depends on it: `cvnlc verify --incremental`
starts from the earlier certificate's levels, and with the content-addressed answer cache every
query it decides anew involves the edited subsystem or a subsystem that reads from it."""
from __future__ import annotations

import json

import pytest

from cvnl_lang.cli import main
from cvnl_lang.generate import vdp_network

pytestmark = pytest.mark.slow


def _mentions(query_id: str, names: set[str]) -> bool:
    return any(part in names for part in query_id.split("."))


def test_an_edit_re_decides_only_its_dependents(tmp_path):
    text = vdp_network(8, seed=2, density=2)
    assert "param mu = [1.96, 0.81," in text  # S1 feeds S6 only; S1 reads from S7
    model = tmp_path / "vdp8.net"
    model.write_text(text)
    out = tmp_path / "out"
    assert main(["verify", str(model), "-o", str(out), "--no-plots", "--jobs", "1"]) == 0
    first = json.loads((out / "report.json").read_text())
    assert first["result"] == "certified" and first["decided"] > 20

    # unchanged model, incremental: nothing is decided again
    assert main(["verify", str(model), "-o", str(out), "--no-plots", "--jobs", "1", "--incremental"]) == 0
    same = json.loads((out / "report.json").read_text())
    assert same["result"] == "certified" and same["decided"] == 0, same["decided_ids"]

    # edit S1's mu: only S1's own queries and those of S6 (which reads S1's state) are decided
    model.write_text(text.replace("param mu = [1.96, 0.81,", "param mu = [1.9, 0.81,"))
    assert main(["verify", str(model), "-o", str(out), "--no-plots", "--jobs", "1", "--incremental"]) == 0
    edited = json.loads((out / "report.json").read_text())
    assert edited["result"] == "certified"
    assert edited["decided"] > 0
    assert edited["decided"] < first["decided"] / 2
    stray = [q for q in edited["decided_ids"] if not _mentions(q, {"S1", "S6"})]
    assert not stray, stray
    assert any(_mentions(q, {"S6"}) and not _mentions(q, {"S1"}) for q in edited["decided_ids"]), \
        "S6's reach query reads S1's box and must be decided again"
    cert = json.loads((out / "certificate.json").read_text())
    assert any(s["name"].endswith("/reused") for s in cert["steps"])
    # the edited certificate stands on its own: re-checked from its files
    assert main(["recheck", str(out)]) == 0
