"""Generated networks: seeded and deterministic, in the paper's ranges, and every file checks."""
from __future__ import annotations

import re
from fractions import Fraction

import pytest

from cvnl_lang.cli import main
from cvnl_lang.generate import power_network, vdp_couplings, vdp_network
from cvnl_lang.generate.power import power_lines
from cvnl_lang.semantics import check_model


def _check(tmp_path, text, name="m.net"):
    path = tmp_path / name
    path.write_text(text)
    system, diagnostics = check_model(str(path))
    errors = [d for d in diagnostics if d.severity == "error"]
    assert not errors, [d.render() for d in errors]
    return system


@pytest.mark.parametrize("n", [1, 2, 3, 30, 100, 300])
def test_vdp_networks_check_and_match_the_drawn_couplings(tmp_path, n):
    system = _check(tmp_path, vdp_network(n, seed=7))
    mu, edges = vdp_couplings(n, 7, 3, Fraction(1, 10))
    assert len(system.subsystems) == n
    assert {(c.target, c.source) for c in system.couplings} == {(f"S{i}", f"S{j}") for i, j, _ in edges}
    assert all(Fraction(1, 2) < m < Fraction(5, 2) for m in mu)
    assert all(0 < abs(m) <= Fraction(1, 10) and i != j for i, j, m in edges)
    per_target = {}
    for i, _, _ in edges:
        per_target[i] = per_target.get(i, 0) + 1
    assert all(k < 3 for k in per_target.values())  # "fewer than density" non-zeros per row


@pytest.mark.parametrize("n", [1, 2, 3, 30, 300])
def test_power_networks_check(tmp_path, n):
    system = _check(tmp_path, power_network(n, seed=2))
    m, d, k, lines = power_lines(n, 2, 2, Fraction(1, 5))
    assert len(system.subsystems) == n
    assert len({(c.target, c.source) for c in system.couplings}) == 2 * len(lines)
    if n >= 3:
        assert len(lines) == n  # the ring
    assert all(Fraction(1, 20) <= w <= Fraction(1, 5) for _, _, w in lines)


@pytest.mark.slow
def test_thousand_subsystems_check(tmp_path):
    system = _check(tmp_path, vdp_network(1000, seed=0, density=4))
    assert len(system.subsystems) == 1000 and len(system.couplings) > 2000
    system = _check(tmp_path, power_network(1000, seed=0, degree=3), "p.net")
    assert len(system.subsystems) == 1000


def test_seeded_and_deterministic():
    assert vdp_network(30, seed=5) == vdp_network(30, seed=5)
    assert vdp_network(30, seed=5) != vdp_network(30, seed=6)
    assert power_network(30, seed=5) == power_network(30, seed=5)
    assert power_network(30, seed=5) != power_network(30, seed=6)


def test_quadratic_by_default_neural_optional(tmp_path):
    text = vdp_network(4, seed=0)
    assert "lyapunov quadratic { Q = identity }" in text and "neural" not in text
    assert re.search(r"steps = \[local, reach\(quadratic\)\]", text) and "level_search = uniform" in text
    system = _check(tmp_path, vdp_network(4, seed=0, neural=True))
    assert "reach(neural)" in system.strategy.steps


def test_generate_command(tmp_path, capsys):
    out = tmp_path / "g.net"
    assert main(["generate", "vdp", "--subsystems", "12", "--seed", "3", "--density", "4", "-o", str(out)]) == 0
    assert out.read_text() == vdp_network(12, seed=3, density=4)
    assert main(["check", str(out)]) == 0
    capsys.readouterr()
    assert main(["generate", "power", "-n", "5", "--seed", "1"]) == 0
    assert capsys.readouterr().out == power_network(5, seed=1)
    assert main(["generate", "vdp", "-n", "0"]) == 3
    assert main(["generate", "vdp", "-n", "3", "--strength", "1e-1"]) == 3   # a plain decimal only
    assert main(["generate", "vdp", "-n", "3", "--strength", "0.005"]) == 3  # not a multiple of 0.01
    assert main(["generate", "vdp", "-n", "3", "--name", "bad name"]) == 3


def test_shipped_scale_examples_are_the_generator_output():
    from pathlib import Path
    root = Path(__file__).resolve().parents[1] / "examples" / "scale"
    assert (root / "vdp30.net").read_text() == vdp_network(30, seed=0)
    assert (root / "power30.net").read_text() == power_network(30, seed=0)
