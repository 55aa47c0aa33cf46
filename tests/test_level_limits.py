"""The report says what holds each subsystem's level (issue 30): its isolated level, its own decrease
under its neighbours' inputs, or its coupling into a neighbour (the per-subsystem search's estimates).
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from cvnl_lang.cli import main

FIRST = (Path(__file__).parents[1] / "examples/getting_started/first.net").read_text()


def _report(tmp_path, text, name):
    model = tmp_path / f"{name}.net"
    model.write_text(text)
    out = tmp_path / name
    assert main(["verify", str(model), "-o", str(out), "--no-estimates", "--no-plots"]) == 0
    return json.loads((out / "report.json").read_text()), (out / "report.md").read_text()


@pytest.mark.slow
def test_what_holds_each_level_follows_the_coupling_strength(tmp_path):
    weak, weak_md = _report(tmp_path, FIRST.replace("0.2 * (", "0.002 * ("), "weak")
    strong, strong_md = _report(tmp_path, FIRST, "strong")
    # nearly uncoupled: each subsystem keeps (almost) its isolated level, and says so
    assert set(weak["level_limits"]) == {"A", "B"}
    assert all(lim["by"] in ("isolated", "uniform") and lim["share_of_isolated"] > 0.95
               for lim in weak["level_limits"].values())
    assert "What holds each level" in weak_md
    # springs 100 times stronger: the couplings hold both below their isolated levels
    lims = strong["level_limits"]
    assert set(lims) == {"A", "B"}
    assert all(lim["by"] in ("own", "coupling") and 0 < lim["share_of_isolated"] < 0.95 for lim in lims.values())
    for n, lim in lims.items():          # the share is the certified level over the isolated one
        assert lim["share_of_isolated"] == pytest.approx(
            strong["final"][n]["level"] / next(r for r in strong["rows"] if r["step"] == "isolated(quadratic)")[
                "levels"][n], rel=1e-9)
    assert "What holds each level" in strong_md
