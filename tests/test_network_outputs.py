"""The network certificate's outputs for people: its set R = {x in D : V(x) <= c} (report/network_sets.py),
`cvnlc simulate` from R, report.md/json's network section and the plots' slices and projections.

The fast tests build a network certificate by hand, whose set is known in closed form; the slow one
runs the pipeline on a chain of three Duffing oscillators joined by springs as stiff as half their
own (not a power network), which the paper's Step 1 fails and the network form certifies."""
from __future__ import annotations

import contextlib
import io
import json
import math
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.report.network_sets import NetworkSet, network_figures
from cvnl_lang.verify.arb.serialize import expr_to_json

LEVEL = Fraction(1, 2)
BOX = {"A": {"x": ["-2", "2"], "v": ["-3/2", "3/2"]}, "B": {"x": ["-1", "1"], "v": ["-2", "2"]}}


def _hand_set() -> NetworkSet:
    """S_A = x^2 + v^2, S_B = x^2 / 2 + v^2 / 4, U = (x_A - x_B)^2 / 2 on D = BOX, level 1/2."""
    xa, va, xb, vb = (sp.Symbol(n, real=True) for n in ("A.x", "A.v", "B.x", "B.v"))
    data = {"level": str(LEVEL), "epsilon_cross": "1/10", "box_scale": "1", "boxes": BOX,
            "claim": "a set built by hand",
            "storages": {"A": expr_to_json(xa ** 2 + va ** 2), "B": expr_to_json(xb ** 2 / 2 + vb ** 2 / 4)},
            "edges": [{"a": "A", "b": "B", "storage": expr_to_json((xa - xb) ** 2 / 2)}],
            "pieces": [{"id": "p", "zero": False}, {"id": "q", "zero": True}], "face_minima": {"A": "1", "B": "1/2"}}
    return NetworkSet(data, {"A": ["x", "v"], "B": ["x", "v"]})


def _value_by_hand(X: np.ndarray) -> np.ndarray:
    xa, va, xb, vb = X.T
    return xa ** 2 + va ** 2 + xb ** 2 / 2 + vb ** 2 / 4 + (xa - xb) ** 2 / 2


def _in_box_by_hand(X: np.ndarray) -> np.ndarray:
    lo = np.array([-2, -1.5, -1, -2])
    return np.all((X >= lo) & (X <= -lo), axis=1)


def test_value_is_the_sum_of_the_storages_and_contains_is_the_sublevel_set_in_the_box():
    ns = _hand_set()
    X = np.random.default_rng(1).uniform(-2.5, 2.5, size=(5000, 4))
    assert np.allclose(ns.value(X), _value_by_hand(X), rtol=1e-12, atol=1e-12)
    want = _in_box_by_hand(X) & (_value_by_hand(X) <= float(LEVEL))
    assert want.any() and not want.all()
    assert np.array_equal(ns.contains(X), want)


def test_draws_lie_in_the_set_and_outside_draws_in_its_rim():
    ns = _hand_set()
    rng = np.random.default_rng(2)
    inside = ns.sample(500, rng, inside=True)
    assert inside.shape == (500, 4)
    assert np.all(_value_by_hand(inside) <= float(LEVEL)) and np.all(_in_box_by_hand(inside))
    outside = ns.sample(300, rng, inside=False, outside_factor=1.2)
    v = _value_by_hand(outside)
    assert np.all((v > float(LEVEL)) & (v <= 1.2 * float(LEVEL))) and np.all(_in_box_by_hand(outside))
    with pytest.raises(ValueError):   # a set that is a point: no draws, said so
        NetworkSet({**ns.data, "level": "0"}, ns.states).sample(10, rng, max_tries=3)


def test_slices_are_the_sets_through_the_origin_of_the_others_and_their_figures():
    ns = _hand_set()
    # slice of A: x^2 + v^2 + x^2 / 2 <= 1/2, an ellipse inside D_A of area pi c / sqrt(3/2);
    # slice of B: x^2 / 2 + v^2 / 4 + x^2 / 2 <= 1/2, area pi c / sqrt(1 / 4)
    c = float(LEVEL)
    assert ns.slice_measure("A") == pytest.approx(math.pi * c / math.sqrt(1.5), rel=0.01)
    assert ns.slice_measure("B") == pytest.approx(math.pi * c / math.sqrt(0.25), rel=0.01)
    P = np.array([[0.3, -0.2]])
    assert ns.slice_values("A", P)[0] == pytest.approx(0.09 + 0.04 + 0.045)
    fig = network_figures(ns)
    assert fig["level"] == c and fig["epsilon_cross"] == pytest.approx(0.1)
    assert fig["node_storages"] == 2 and fig["edge_storages"] == 1
    assert (fig["pieces"], fig["pieces_proved"], fig["pieces_zero"]) == (2, 1, 1)
    assert fig["boxes"]["A"] == {"x": [-2.0, 2.0], "v": [-1.5, 1.5]}
    assert fig["slices"]["A"]["box_measure"] == pytest.approx(12.0)
    assert fig["slice_total"] == pytest.approx(ns.slice_measure("A") + ns.slice_measure("B"))
    assert "A.x" in fig["storages"]["A"] and fig["edge_storage_formulas"][0]["a"] == "A"


def test_a_storage_in_another_subsystems_states_is_rejected():
    ns = _hand_set()
    xb = sp.Symbol("B.x", real=True)
    bad = {**ns.data, "storages": {**ns.data["storages"], "A": expr_to_json(xb ** 2)}}
    with pytest.raises(ValueError):
        NetworkSet(bad, ns.states)


CHAIN = """\
import oscillators
import couplings

network duffing_chain3 {
  param a = [1.0, 0.8, 1.2]
  param b = [0.2, 0.1, 0.3]
  param c = [0.6, 0.5, 0.7]
  param spring = 0.5
  param E = [[1, 2], [2, 3]]

  for i in 1..3: subsystem D[i] = Duffing(a = a[i], b = b[i], c = c[i], x_max = 2, v_max = 3)
  for (i, j) in E {
    coupling D[i] <- D[j] = Spring(k = spring, into = v, position = x)
    coupling D[j] <- D[i] = Spring(k = spring, into = v, position = x)
  }

  lyapunov quadratic { }
  verify { solver = builtin; steps = [local, reach(quadratic)]; level_search = uniform }
}
"""


@pytest.fixture(scope="module")
def chain_run(tmp_path_factory):
    from cvnl_lang.cli import main
    root = tmp_path_factory.mktemp("network_outputs")
    model, out = root / "chain3.net", root / "out"
    model.write_text(CHAIN)
    said = io.StringIO()
    with contextlib.redirect_stdout(said):
        rc = main(["verify", str(model), "-o", str(out), "--no-estimates", "--jobs", "1"])
    return rc, out, said.getvalue()


@pytest.mark.slow
def test_network_form_outputs_end_to_end(chain_run):
    from cvnl_lang.cli import main
    from cvnl_lang.report.network_sets import network_set
    from cvnl_lang.verify.simulate import sample_network_set
    rc, out, said = chain_run
    assert rc == 0
    cert = json.loads((out / "certificate.json").read_text())
    assert cert["result"] == "certified" and cert["form"] == "network" and cert["region"] == {}
    assert not next(s for s in cert["steps"] if s["name"] == "local")["ok"], "the paper's Step 1 fails here"
    level = float(Fraction(cert["network_certificate"]["level"]))
    assert level > 0

    # the result line says which form and its level, not a product region's area
    line = next(x for x in said.splitlines() if x.startswith("result:"))
    assert line.startswith("result: certified (network form); level c = ") and f"{level:.6g}" in line
    assert "total certified area" not in line

    rep = json.loads((out / "report.json").read_text())
    net = rep["network_form"]
    ns = network_set(cert)
    assert rep["network"] == "duffing_chain3" and rep["form"] == "network"
    assert net["level"] == level and net["level_exact"] == cert["network_certificate"]["level"]
    assert net["node_storages"] == 3 and net["edge_storages"] == 2
    for n in ("D1", "D2", "D3"):
        assert 0 < net["slices"][n]["measure"] < net["slices"][n]["box_measure"]
        assert net["slices"][n]["measure"] == pytest.approx(ns.slice_measure(n))
    assert rep["final_total_area"] == pytest.approx(net["slice_total"])
    md = (out / "report.md").read_text()
    assert "## Network certificate" in md and f"c = {level:.6g}" in md and "(network form)" in md
    assert "slice through the origin of the other subsystems" in md
    network_row = next(r for r in rep["rows"] if r["step"] == "network form")
    assert network_row["total_area"] is None, "no area of a product region that does not exist"

    # `cvnlc simulate OUT -n 200`: every trajectory from R converges
    said = io.StringIO()
    with contextlib.redirect_stdout(said):
        sim_rc = main(["simulate", str(out), "-n", "200"])
    sim = json.loads(said.getvalue().strip().splitlines()[-1])
    assert sim_rc == 0 and sim["form"] == "network"
    assert sim["inside"] == 200 and sim["inside_converged"] == 200
    assert sim["outside"] > 0
    # and its starting points are points of R (the same seed draws the same points)
    X = sample_network_set(cert, 200, np.random.default_rng(0), inside=True)
    assert X.shape == (200, 6) and np.all(ns.contains(X))

    # the report's trajectory section (run here with --no-estimates: its simulation, asked for directly)
    from cvnl_lang.report.tables import _simulation_lines
    from cvnl_lang.verify.outputs.write import _simulate
    report_sim = _simulate(cert, 40)
    assert "error" not in report_sim and report_sim["inside_converged"] == report_sim["inside"] == 40
    text = "\n".join(_simulation_lines({"estimate": True, **report_sim}))
    assert "R = {x in D : V(x) <= c}" in text and "**40/40** converged" in text

    for n in ("D1", "D2", "D3"):
        assert (out / "plots" / f"sets_{n}.png").stat().st_size > 10_000


@pytest.mark.slow   # about 3 s, most of it importing the plotting modules
def test_network_plots_of_a_1d_and_a_3d_subsystem():
    """A 1-D subsystem's slice is drawn as intervals, a 3-D one's on coordinate planes through the origin."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from types import SimpleNamespace

    from cvnl_lang.report.set_plots import network_sets_figure
    q, a, b, c = (sp.Symbol(n, real=True) for n in ("P.q", "Q.a", "Q.b", "Q.c"))
    data = {"level": "3/10", "epsilon_cross": "0", "box_scale": "1",
            "boxes": {"P": {"q": ["-1", "1"]}, "Q": {s: ["-1", "1"] for s in "abc"}},
            "storages": {"P": expr_to_json(q ** 2), "Q": expr_to_json(a ** 2 + b ** 2 + c ** 2)},
            "edges": [{"a": "P", "b": "Q", "storage": expr_to_json((q - a) ** 2 / 2)}]}
    ns = NetworkSet(data, {"P": ["q"], "Q": ["a", "b", "c"]})
    draws = ns.sample(400, np.random.default_rng(0))
    subs = {n: SimpleNamespace(name=n, states=[SimpleNamespace(name=s, lo=-1.0, hi=1.0) for s in ns.states[n]])
            for n in ns.names}
    # the 1-D slice {q : q^2 + q^2 / 2 <= 3/10} is |q| <= 1/sqrt(5)
    assert ns.slice_measure("P") == pytest.approx(2 / math.sqrt(5), rel=0.01)
    fig = network_sets_figure(plt, "hand", subs["P"], ns, draws, [], {})
    assert len(fig.axes) == 1
    labels = [t.get_text() for t in fig.axes[0].get_yticklabels()]
    assert any("slice of R" in t and "too small" not in t for t in labels)
    plt.close(fig)
    fig = network_sets_figure(plt, "hand", subs["Q"], ns, draws, [], {})
    assert len(fig.axes) == 3   # the three coordinate planes of a 3-D subsystem
    assert all(ax.collections for ax in fig.axes), "each plane draws the slice's curve and the draws"
    plt.close(fig)
