"""Reports and plots for networks of any shape: subsystems with any names, of dimension 1, 2, 3
and more; certified measures (length, area, volume, n-volume) and their plots."""
from __future__ import annotations

import json
import math
import warnings
from fractions import Fraction
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.cli import main
from cvnl_lang.compiler.ir import StateIR
from cvnl_lang.compiler.passes.candidates import Candidate
from cvnl_lang.report.measure import MC_SAMPLES, ellipsoid_volume, sublevel_measure
from cvnl_lang.report.tables import render_markdown

ROOT = Path(__file__).resolve().parents[1]

# A 1-D, a 2-D and a 3-D subsystem, Hurwitz and weakly coupled, named neither S1..Sn nor in order.
SHAPES = """
network shapes {
  subsystem left {
    state u in [-1, 1]
    der u = -u - u^3
  }

  subsystem right {
    state x in [-2, 2]
    state y in [-2, 2]
    der x = y
    der y = -x - y
  }

  subsystem hub {
    state p in [-2, 2]
    state q in [-2, 2]
    state r in [-2, 2]
    der p = -p + 0.1 * q * r
    der q = -q
    der r = -2 * r
  }

  coupling left <- hub: der u += 0.05 * hub.p
  coupling right <- left: der y += 0.1 * left.u
  coupling hub <- right: der q += 0.05 * right.x

  lyapunov quadratic { Q = identity }
  verify { steps = [local, reach(quadratic)] }
}
"""

# toy2's 2-D subsystem A before reports learned other dimensions: its area at its certified level
# on the 1001 x 2201 grid (the README's Table I measure), which must not move.
TOY2_A_AREA = {"333333/100000": 9.352682755681393}


def _verify(model: Path, out: Path) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # matplotlib's warnings are UserWarnings
        assert main(["verify", str(model), "-o", str(out), "--jobs", "1"]) == 0
    return json.loads((out / "report.json").read_text())


@pytest.fixture(scope="module")
def shapes_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("shapes")
    (root / "shapes.net").write_text(SHAPES)
    out = root / "out"
    rep = _verify(root / "shapes.net", out)
    return rep, json.loads((out / "certificate.json").read_text()), out


def _level(region_entry) -> float:
    return float(Fraction(region_entry["level"]))


@pytest.mark.slow
def test_the_header_names_every_subsystem_in_model_order(shapes_run):
    rep, _cert, out = shapes_run
    assert rep["subsystems"] == ["left", "right", "hub"]
    header = next(ln for ln in (out / "report.md").read_text().splitlines() if ln.startswith("| step "))
    assert header.endswith("| left | right | hub |")
    assert "sum of measures" in header  # a length, an area and a volume are not one measure


@pytest.mark.slow
def test_the_header_names_subsystems_even_without_a_certified_region(shapes_run):
    rep = dict(shapes_run[0], final={}, final_area={}, final_measures={}, final_total_area=0.0)
    text = render_markdown(rep)
    assert "| left | right | hub |" in text
    assert "| hub | 3 | – | – |" in text


@pytest.mark.slow
def test_measures_are_labelled_by_dimension(shapes_run):
    rep, _cert, out = shapes_run
    kinds = {n: m["measure"] for n, m in rep["final_measures"].items()}
    assert kinds == {"left": "length", "right": "area", "hub": "volume"}
    text = (out / "report.md").read_text()
    assert "| left | 1 | quadratic |" in text and "| length | exact (interval) |" in text
    assert "| volume | grid estimate" in text


@pytest.mark.slow
def test_the_interval_length_is_exact(shapes_run):
    rep, cert, _out = shapes_run
    left = cert["region"]["left"]
    p = float(Fraction(left["P"][0][0]))
    r = math.sqrt(_level(left) / p)
    assert rep["final_area"]["left"] == pytest.approx(min(r, 1.0) - max(-r, -1.0), rel=1e-12)
    assert rep["final_measures"]["left"]["estimate"] is False


@pytest.mark.slow
def test_the_volume_estimate_is_close_to_the_exact_ellipsoid(shapes_run):
    rep, cert, _out = shapes_run
    hub = cert["region"]["hub"]
    P = np.array([[float(Fraction(v)) for v in row] for row in hub["P"]])
    level = _level(hub)
    assert np.all(np.sqrt(level * np.diag(np.linalg.inv(P))) <= 2.0)  # inside the domain
    exact = 4.0 / 3.0 * math.pi * math.sqrt(level ** 3 / np.linalg.det(P))
    assert rep["final_area"]["hub"] == pytest.approx(exact, rel=0.02)
    assert rep["final_measures"]["hub"]["estimate"] is True


@pytest.mark.slow
def test_every_subsystem_is_plotted(shapes_run):
    _rep, _cert, out = shapes_run
    for name in ("left", "right", "hub", "convergence"):
        stem = name if name == "convergence" else f"sets_{name}"
        for ext in ("png", "pdf"):
            assert (out / "plots" / f"{stem}.{ext}").stat().st_size > 1000


@pytest.mark.slow   # 3.5-4.5 s: a whole verification; the fast subset keeps under 90 s
def test_toy2_planar_area_is_unchanged(tmp_path):
    rep = _verify(ROOT / "examples" / "toy" / "toy2.net", tmp_path / "out")
    cert = json.loads((tmp_path / "out" / "certificate.json").read_text())
    a = cert["region"]["A"]
    # the reference grid recomputed independently: nodes of a 1001 x 2201 grid of the box
    P = np.array([[float(Fraction(v)) for v in row] for row in a["P"]])
    X, Y = np.meshgrid(np.linspace(-2, 2, 1001), np.linspace(-2, 2, 2201), indexing="ij")
    V = P[0, 0] * X * X + 2 * P[0, 1] * X * Y + P[1, 1] * Y * Y
    assert rep["final_area"]["A"] == pytest.approx(16.0 * np.count_nonzero(V <= _level(a)) / V.size, rel=1e-9)
    if a["level"] in TOY2_A_AREA:
        assert rep["final_area"]["A"] == TOY2_A_AREA[a["level"]]
    assert rep["final_measures"]["B"]["measure"] == "length"


# -- subsystems of higher dimension and clipped intervals, measured and drawn directly --

def _quadratic(name: str, P: sp.Matrix, bounds, kind: str = "quadratic"):
    xs = sp.symbols(" ".join(f"{name}_{k}" for k in range(P.shape[0])), real=True)
    xs = xs if isinstance(xs, tuple) else (xs,)
    x = sp.Matrix(xs)
    V = sp.expand((x.T * P * x)[0, 0])
    cand = Candidate(name, kind, V, [sp.expand(v) for v in 2 * P * x], {},
                     {"P": P} if kind == "quadratic" else {}, tuple(xs))
    sub = SimpleNamespace(name=name, states=tuple(StateIR(f"s{k}", lo, hi) for k, (lo, hi) in enumerate(bounds)))
    return cand, sub


def test_the_interval_is_clipped_to_the_domain():
    cand, sub = _quadratic("line", sp.Matrix([[2]]), [("-0.5", "1")])
    m = sublevel_measure(cand, sub, Fraction(1))
    assert m.value == pytest.approx(math.sqrt(0.5) + 0.5, rel=1e-12) and not m.estimate


def test_four_dimensional_measures():
    P = sp.diag(1, 2, 3, 4)
    box = [("-1", "1")] * 4
    cand, sub = _quadratic("tail", P, box)
    exact = ellipsoid_volume(np.diag([1.0, 2.0, 3.0, 4.0]), 0.8)
    assert exact == pytest.approx(math.pi ** 2 / 2 * 0.8 ** 2 / math.sqrt(24), rel=1e-12)
    inside = sublevel_measure(cand, sub, 0.8)
    assert inside.value == pytest.approx(exact, rel=1e-12) and inside.method.startswith("exact")
    outside = sublevel_measure(cand, sub, 2.0)  # pokes out of the box: sampled
    assert outside.estimate and outside.stderr > 0 and "Monte Carlo" in outside.method
    assert str(MC_SAMPLES) in outside.method
    # the same set, from a candidate without a quadratic form: the Monte Carlo estimate
    sampled, sub2 = _quadratic("tail", P, box, kind="polynomial")
    mc = sublevel_measure(sampled, sub2, 0.8)
    assert abs(mc.value - exact) < 4 * mc.stderr


def test_four_dimensional_sets_plot_as_two_slices_without_warnings(tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cvnl_lang.report.set_plots import certified_sets, sets_figure

    cand, sub = _quadratic("tail", sp.diag(1, 2, 3, 4), [("-1", "1")] * 4)
    # isolated at 0.8; interconnected at 50, which covers the whole of every slice
    outcome = SimpleNamespace(isolated={"quadratic": {"tail": SimpleNamespace(ok=True, outer=0.8)}})
    sets = certified_sets(outcome, {"quadratic": {"tail": cand}}, "tail", {"quadratic": {"tail": 50.0}})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = sets_figure(plt, "net", sub, sets, {"quadratic": {"tail": cand}})
        fig.savefig(tmp_path / "tail.png")
    assert len(fig.axes) == 2 and "first two coordinate planes" in fig._suptitle.get_text()
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert labels == ["quadratic, isolated", "quadratic, interconnected (covers the whole plot)"]
    plt.close(fig)


@pytest.mark.parametrize("layout", [("cells", 41), ("samples", 50_000, 7)])
def test_float32_cells_and_samples_count_as_a_float64_evaluation(layout):
    """Networks are evaluated in float32 on cell grids and samples too, with the points near a
    level re-evaluated in float64: the counts must be those of a float64 evaluation."""
    from cvnl_lang.compiler.obligation import NeuralFunction
    from cvnl_lang.report import area

    dim = 3 if layout[0] == "cells" else 4
    xs = sp.symbols(" ".join(f"n_{k}" for k in range(dim)), real=True)
    rng = np.random.default_rng(5)
    layers = ((rng.normal(size=(16, dim)) * 2, rng.normal(size=16)), (rng.normal(size=(1, 16)), rng.normal(size=1)))
    nf = NeuralFunction("V_net", tuple(xs), layers, "tanh")
    cand = Candidate("net", "neural", nf.applied(), nf.gradient(), {nf.name: nf}, {}, tuple(xs))
    sub = SimpleNamespace(name="net", states=tuple(StateIR(f"s{k}", "-1", "2") for k in range(dim)))
    grid = area.grid_values(cand, sub, layout)
    assert grid.V.dtype == np.float32 and grid.band > 0
    V64 = area.values_at(cand, grid.points(np.arange(grid.V.size)))
    for level in np.quantile(V64, [0.05, 0.5, 0.9]) * (1 + 1e-9):
        assert grid.count_below(float(level)) == int(np.count_nonzero(V64 <= level))
