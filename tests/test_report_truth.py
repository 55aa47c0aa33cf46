"""report/truth.py: simulation estimates beside the certificate (true isolated regions of
attraction, the compositional limit), checked against regions known in closed form, and kept
out of the certificate."""
from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import pytest
import sympy as sp

from cvnl_lang.cli import main
from cvnl_lang.compiler.load import load_ir
from cvnl_lang.compiler.passes.derive import derive
from cvnl_lang.report import truth

ROOT = Path(__file__).resolve().parents[1]
TOY2 = ROOT / "examples" / "toy" / "toy2.net"
CUBIC = ROOT / "tests" / "data" / "truth" / "cubic.net"


def _estimate(path, certified=None):
    ir = load_ir(path)
    return truth.public(truth.estimate(SimpleNamespace(ir=ir, der=derive(ir)), certified or {}))


def _cell(side: int, lo: float, hi: float) -> float:
    return (hi - lo) / (side - 1)


def test_toy2_isolated_regions_are_the_whole_boxes():
    est = _estimate(TOY2)
    assert est["estimate"] is True
    A, B = est["subsystems"]["A"], est["subsystems"]["B"]
    # A: x' = y, y' = -x - y (linear, Hurwitz): every point of [-2, 2]^2 converges
    assert A["measure"] == "area" and A["isolated"]["value"] == pytest.approx(16.0, abs=1e-9)
    # B: z' = -z - z^3: every point of [-1, 1] converges
    assert B["measure"] == "length" and B["isolated"]["value"] == pytest.approx(2.0, abs=1e-9)
    assert not A["notes"] and not B["notes"]


def test_cubic_isolated_regions_match_the_closed_form():
    """u' = -u + u^3 has the region of attraction (-1, 1): C = (-1, 1)^2 (area 4), D = (-1, 1)
    (length 2); the grid can miss about a cell on each edge."""
    est = _estimate(CUBIC)
    C, D = est["subsystems"]["C"], est["subsystems"]["D"]
    h2 = _cell(truth.GRID[2], -2, 2)
    assert C["isolated"]["grid"] == "121 x 121"
    assert C["isolated"]["value"] == pytest.approx(4.0, abs=2 * h2 * (2 + 2))
    assert C["isolated"]["value"] <= 4.0
    h1 = _cell(truth.GRID[1], -2, 2)
    assert D["isolated"]["value"] == pytest.approx(2.0, abs=2 * h1)


def test_cubic_compositional_limit_matches_the_closed_form():
    """With the neighbour anywhere in its factor, v' = -v + v^3 + 0.05 v w (|w| < r_D) keeps
    |v| < sqrt(1 - 0.05 r_D), and w' = -w + w^3 + 0.05 w u (|u| < 1) keeps |w| < sqrt(0.95): the
    self-consistent factors are C = (-1, 1) x (-r_C, r_C), D = (-r_D, r_D) with these radii."""
    est = _estimate(CUBIC)
    C, D = est["subsystems"]["C"], est["subsystems"]["D"]
    r_D = math.sqrt(0.95)
    r_C = math.sqrt(1 - 0.05 * r_D)
    stride = truth.LIMIT_STRIDE
    h2 = _cell((truth.GRID[2] - 1) // stride[2] + 1, -2, 2)
    h1 = _cell((truth.GRID[1] - 1) // stride[1] + 1, -2, 2)
    assert C["limit"]["grid"] == "61 x 61" and C["limit"]["settled"]
    assert C["limit"]["value"] == pytest.approx(2 * 2 * r_C, abs=2 * h2 * (2 + 2 * r_C))
    assert D["limit"]["value"] == pytest.approx(2 * r_D, abs=2 * h1)
    for r, cell in ((C, h2 * (2 + 2)), (D, h1)):
        assert r["limit"]["value"] <= r["isolated"]["value"] + cell


WEAK = ROOT / "tests" / "data" / "truth" / "weak_pendulums.net"


def test_weak_couplings_leave_the_limit_near_the_isolated_regions():
    """Lightly damped pendulums (decay rate 0.14, the horizon clipped at 40 below 10 / rate) with
    couplings a twelfth of their restoring force: the worst inputs keep each ringing at about
    0.05 / 0.28 for half the horizon; once they stop it converges, and the limit must stay near the
    isolated region within the box (the horizon's rest alone was too short: the limit was 0.48 of
    11.76). The limit's trajectories never leave the box (a certified set is invariant in it), so
    it is measured against the isolated region of points that converge without leaving the box:
    7.236 by an independent simulation (RK4, dt 0.01, T = 80, a 301 x 301 grid of the box), against
    11.76 when trajectories may leave the box up to three times its size (the isolated estimate)."""
    est = _estimate(WEAK)
    h = (_cell(61, -1.5, 1.5), _cell(61, -3, 3))
    in_box = 7.236
    for n in ("A", "B"):
        r = est["subsystems"][n]
        iso, lim = r["isolated"]["value"], r["limit"]["value"]
        assert iso == pytest.approx(11.76, abs=0.3)
        assert lim >= 0.95 * in_box
        assert lim <= in_box + 2 * (3 * 2 * h[1] + 6 * 2 * h[0])   # a cell along the edges of the limit grid
        assert r["limit"]["settled"]


@pytest.mark.slow   # about 6 s: a whole verification
def test_the_limit_is_not_below_the_certified_regions_of_a_weak_network(tmp_path):
    out = tmp_path / "weak"
    assert main(["verify", str(WEAK), "-o", str(out), "--no-plots"]) == 0
    te = json.loads((out / "report.json").read_text())["truth_estimates"]
    for n in ("A", "B"):
        r = te["subsystems"][n]
        assert r["certified"] > 1.0   # certified, so the comparison says something
        assert r["limit"]["value"] >= r["certified"]


def test_failures_are_notes_not_errors():
    ir = load_ir(TOY2)
    der = derive(ir)
    (x, y) = der.subsystems["A"].symbols
    unknown = sp.Function("nowhere_defined")
    der.subsystems["A"].f = sp.Matrix([y, unknown(x)])   # cannot be evaluated by numpy
    est = truth.public(truth.estimate(SimpleNamespace(ir=ir, der=der), {}))
    A, B = est["subsystems"]["A"], est["subsystems"]["B"]
    assert A["isolated"] is None and A["limit"] is None and A["notes"]
    assert B["isolated"]["value"] == pytest.approx(2.0, abs=1e-9)
    assert est["total"]["isolated"] is None   # a total only when every subsystem has an estimate


def _without_timings(x):
    if isinstance(x, dict):
        return {k: _without_timings(v) for k, v in x.items() if k not in ("wall_s", "time_s", "timings")}
    if isinstance(x, list):
        return [_without_timings(v) for v in x]
    return x


@pytest.mark.slow   # 3.5-4.5 s: a whole verification; the fast subset keeps under 90 s
def test_verify_toy2_reports_estimates_outside_the_certificate(tmp_path):
    out = tmp_path / "with"
    assert main(["verify", str(TOY2), "-o", str(out)]) == 0
    rep = json.loads((out / "report.json").read_text())
    te = rep["truth_estimates"]
    assert te["estimate"] is True and "simulation" in te["method"] and "simulation" in te["limit_method"]
    for n in ("A", "B"):
        r = te["subsystems"][n]
        assert r["certified"] == pytest.approx(rep["final_area"][n])
        cell = {"A": 4 / 60 * 4, "B": 2 / 500}[n]   # a cell along the edges of the limit grid
        assert r["limit"]["value"] <= r["isolated"]["value"] + cell
        assert r["limit"]["value"] >= r["certified"] - cell   # toy2 is certified
        assert r["certified_over_isolated"] == pytest.approx(r["certified"] / r["isolated"]["value"])
    md = (out / "report.md").read_text()
    assert "How far from the truth (**estimate**" in md and "certified / true" in md
    cert_text = (out / "certificate.json").read_text()
    assert "truth" not in cert_text and "simulation estimate" not in cert_text

    # the certificate is the same without the estimates (up to timings)
    bare = tmp_path / "without"
    assert main(["verify", str(TOY2), "-o", str(bare), "--no-plots", "--no-estimates"]) == 0
    a = json.loads(cert_text)
    b = json.loads((bare / "certificate.json").read_text())
    assert _without_timings(a) == _without_timings(b)
    rep_b = json.loads((bare / "report.json").read_text())
    assert "simulation" not in rep_b
    assert _without_timings({k: v for k, v in rep.items() if k not in ("truth_estimates", "simulation")}) == \
        _without_timings({k: v for k, v in rep_b.items() if k != "truth_estimates"})


@pytest.mark.slow   # 3.5-4.5 s: a whole verification; the fast subset keeps under 90 s
def test_the_report_simulates_from_inside_and_from_just_outside_the_certified_set(tmp_path, capsys):
    """What `cvnlc simulate` reports, in the report too (toy2: a 2-D and a 1-D subsystem)."""
    out = tmp_path / "toy"
    assert main(["verify", str(TOY2), "-o", str(out), "--no-plots"]) == 0
    rep = json.loads((out / "report.json").read_text())
    sim = rep["simulation"]
    assert sim["estimate"] is True and sim["inside"] == 200 and sim["inside_converged"] == 200
    assert 0 < sim["outside"] <= 200 and 0 <= sim["outside_converged"] <= sim["outside"]
    md = (out / "report.md").read_text()
    assert "Trajectories (**estimate**" in md
    assert f"**{sim['inside_converged']}/{sim['inside']}** converged" in md
    assert f"**{sim['outside_converged']}/{sim['outside']}** converged" in md
    # the same trajectories as the command's (same seed and count)
    capsys.readouterr()
    assert main(["simulate", str(out), "-n", "200"]) == 0
    cmd = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {k: cmd[k] for k in ("inside", "inside_converged", "outside", "outside_converged")} == \
        {k: sim[k] for k in ("inside", "inside_converged", "outside", "outside_converged")}


def _limit_cycle_area(mu: float) -> float:
    """Area inside the Van der Pol limit cycle (x' = y, y' = -x + mu (1 - x^2) y), by adaptive
    integration onto the cycle and the shoelace formula over one period: independent of
    report/truth.py."""
    import numpy as np
    from scipy.integrate import solve_ivp

    sol = solve_ivp(lambda t, z: [z[1], -z[0] + mu * (1 - z[0] ** 2) * z[1]], [0, 80], [0.1, 0.0],
                    rtol=1e-10, atol=1e-12, dense_output=True)
    x, y = sol.sol(np.linspace(60, 80, 400_001))
    up = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    xs, ys = x[up[0]:up[1] + 1], y[up[0]:up[1] + 1]
    return 0.5 * abs(float(np.dot(xs, np.roll(ys, 1)) - np.dot(ys, np.roll(xs, 1))))


def test_reversed_van_der_pol_region_is_inside_its_limit_cycle():
    est = _estimate(ROOT / "tests" / "data" / "truth" / "rvdp.net")
    R = est["subsystems"]["R"]
    truth_area = _limit_cycle_area(1.0)   # about 13.72
    h = (_cell(truth.GRID[2], -2.5, 2.5), _cell(truth.GRID[2], -5.5, 5.5))
    # the cycle spans about 4 x 5.4: a cell's width along its edges
    assert R["isolated"]["value"] == pytest.approx(truth_area, abs=2 * (4 * h[1] + 5.4 * h[0]))
    assert R["limit"]["value"] <= R["isolated"]["value"] + 2 * (4 * 2 * h[1] + 5.4 * 2 * h[0])


def test_estimates_can_be_skipped(tmp_path):
    from cvnl_lang.cli import main
    out = tmp_path / "toy"
    assert main(["verify", str(ROOT / "examples" / "toy" / "toy2.net"), "-o", str(out), "--no-plots",
                 "--no-estimates"]) == 0
    te = json.loads((out / "report.json").read_text())["truth_estimates"]
    assert te["estimate"] is True and "skipped" in te["error"] and te["subsystems"] == {}


def test_a_network_form_slice_gets_no_ratio_to_the_product_limit():
    """A network certificate's slice is not a factor of a product set, so the report gives no
    certified / limit ratio for it (duffing_ring printed 1481.7% beside its in-box product limit)."""
    from cvnl_lang.report.tables import _truth_table
    row = {"dimension": 2, "certified": 14.99, "isolated": {"value": 24.0, "grid": "121 x 121"},
           "limit": {"value": 0.29, "grid": "61 x 61"}, "certified_over_isolated": 0.625,
           "certified_over_limit": 51.7, "notes": []}
    te = {"subsystems": {"D1": row}, "wall_s": 1.0, "method": "m", "limit_method": "l",
          "total": {"certified": 14.99, "isolated": 24.0, "limit": 0.29, "certified_over_isolated": 0.625,
                    "certified_over_limit": 51.7}}
    product = "\n".join(_truth_table({"truth_estimates": te, "total_label": "total area"}, ["D1"]))
    network = "\n".join(_truth_table({"truth_estimates": te, "total_label": "total area", "network_form": {"level": "3.3"}},
                                     ["D1"]))
    assert "5170.0%" in product and "5170.0%" not in network
    assert "| 0.29 | – |" in network and "no ratio is given" in network
