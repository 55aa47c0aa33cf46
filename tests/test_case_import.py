"""Real grids as .net models (`cvnlc generate power --case`, cvnl_lang/generate/case_import.py).

The network algebra is checked against independent eliminations on small hand-built networks (no
pandapower: fast). The generated models are checked through cvnl's own loader: the origin is an exact
equilibrium, the couplings mirror each other, and a simulation of the written case39 model agrees
with an independent numpy implementation of the swing equations (its own reduced network, built
from pandapower's internal Ybus and the case's load table). Bad input exits 3 with a message.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from cvnl_lang.cli import main
from cvnl_lang.generate.case_text import dec, linear_combination, text_of
from cvnl_lang.generate.kron import (extended_admittance, internal_emfs, kron_reduce, load_admittances,
                                     lossless_power)


# ---------------------------------------------------------------- network algebra (fast)
def _random_network(rng, n):
    """A connected symmetric admittance matrix of n nodes (lines with R + jX) and shunts."""
    y = np.zeros((n, n), dtype=complex)
    for i in range(n):
        for j in (i + 1, *rng.choice(n, 2)):
            j = int(j) % n
            if j == i:
                continue
            line = 1 / complex(rng.uniform(0.001, 0.02), rng.uniform(0.02, 0.2))
            y[i, i] += line
            y[j, j] += line
            y[i, j] -= line
            y[j, i] -= line
    y[np.arange(n), np.arange(n)] += rng.uniform(0.1, 0.5, n) + 1j * rng.uniform(-0.1, 0.1, n)
    return y


def _eliminate_one_by_one(y, keep, grounded=()):
    """Gaussian elimination node by node: Y_ij -= Y_ik Y_kj / Y_kk (the textbook Kron step)."""
    y = y.copy()
    nodes = [k for k in range(y.shape[0]) if k not in grounded]
    y = y[np.ix_(nodes, nodes)]
    names = list(nodes)
    for k in [n for n in nodes if n not in keep]:
        p = names.index(k)
        y = y - np.outer(y[:, p], y[p, :]) / y[p, p]
        y = np.delete(np.delete(y, p, 0), p, 1)
        names.pop(p)
    order = [names.index(k) for k in keep]
    return y[np.ix_(order, order)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kron_reduction_equals_elimination_node_by_node_and_the_solved_network(seed):
    rng = np.random.default_rng(seed)
    y = _random_network(rng, 7)
    keep = [5, 1, 6]
    reduced = kron_reduce(y, keep)
    assert np.allclose(reduced, _eliminate_one_by_one(y, keep), atol=1e-10)
    # the reduced network carries the currents the full one does when the other nodes inject nothing
    e = rng.normal(size=3) + 1j * rng.normal(size=3)
    inner = [k for k in range(7) if k not in keep]
    v_inner = -np.linalg.solve(y[np.ix_(inner, inner)], y[np.ix_(inner, keep)] @ e)
    full_v = np.zeros(7, dtype=complex)
    full_v[keep], full_v[inner] = e, v_inner
    assert np.allclose((y @ full_v)[keep], reduced @ e, atol=1e-10)
    assert np.allclose((y @ full_v)[inner], 0, atol=1e-10)


def test_a_grounded_node_is_a_node_held_at_zero_volts():
    rng = np.random.default_rng(5)
    y = _random_network(rng, 6)
    keep = [0, 4]
    grounded = kron_reduce(y, keep, grounded=[2])
    assert np.allclose(grounded, _eliminate_one_by_one(y, keep, grounded=[2]), atol=1e-10)
    stiff = y.copy()
    stiff[2, 2] += 1e9          # a huge shunt to ground: the limit of a bolted fault
    assert np.allclose(kron_reduce(stiff, keep), grounded, atol=1e-6)
    assert not np.allclose(kron_reduce(y, keep), grounded, atol=1e-3)


def test_internal_emfs_and_load_admittances_deliver_the_power_flow():
    v = np.array([1.02 * np.exp(0.1j), 0.98 * np.exp(-0.3j)])
    s = np.array([2.5 + 0.4j, -0.7 + 1.1j])
    xd = np.array([0.05, 0.2])
    e = internal_emfs(v, s, xd)
    current = (e - v) / (1j * xd)
    assert np.allclose(v * np.conj(current), s)
    y = load_admittances(v, np.array([0.9 + 0.3j, 1.25 + 0.5j]))
    assert np.allclose(v * np.conj(y * v), [0.9 + 0.3j, 1.25 + 0.5j])


def test_two_machines_on_a_line_give_the_textbook_transfer_admittance():
    """Two machines behind x'_d on one lossless line x, no loads: B_12 = 1 / (x'_1 + x + x'_2)."""
    x, x1, x2 = 0.3, 0.1, 0.2
    ybus = np.array([[1 / (1j * x), -1 / (1j * x)], [-1 / (1j * x), 1 / (1j * x)]])
    y_ext = extended_admittance(ybus, np.zeros(2), [0, 1], np.array([x1, x2]))
    reduced = kron_reduce(y_ext, [2, 3])
    assert np.allclose(reduced[0, 1], 1j / (x1 + x + x2))
    e = np.array([1.1 * np.exp(0.4j), 1.0])
    assert np.allclose(lossless_power(reduced, e), [1.1 / (x1 + x + x2) * math.sin(0.4),
                                                    -1.1 / (x1 + x + x2) * math.sin(0.4)])


def test_numbers_are_exact_decimals_of_eight_digits():
    assert text_of(dec(1 / 3)) == "0.33333333"
    assert text_of(dec(-123456.789e3)) == "-123456790"
    assert text_of(dec(2.5e-7)) == "0.00000025"
    assert linear_combination([(dec(-2.0), "sin(x)"), (dec(0), "y"), (dec(0.5), "(cos(x) - 1)")]) == \
        "2 * sin(x) + 0.5 * (cos(x) - 1)".replace("2 *", "-2 *", 1)
    assert linear_combination([]) == "0"


# ---------------------------------------------------------------- generated models (pandapower)
def _vector_field(path):
    """(state symbols, right-hand side) of a .net model through cvnl's loader and sympy."""
    from cvnl_lang.compiler.load import load_ir
    from cvnl_lang.compiler.symbolic import state_symbol, subsystem_field, subsystem_symbols, to_sympy
    system = load_ir(path)
    symbols, rhs = [], {}
    for sub in system.subsystems:
        for sym, f in zip(subsystem_symbols(sub), subsystem_field(sub)):
            symbols.append(sym)
            rhs[sym] = f
    for c in system.couplings:
        rhs[state_symbol(c.target, c.state)] += to_sympy(c.expr)
    return system, symbols, [rhs[s] for s in symbols]


@pytest.fixture(scope="module")
def case39(tmp_path_factory):
    out = tmp_path_factory.mktemp("case39")
    assert main(["generate", "power", "--case", "case39", "-o", str(out / "ieee39.net")]) == 0
    assert main(["generate", "power", "--case", "case39", "--conductances", "keep", "--faults", "16",
                 "-o", str(out / "ieee39_keep.net")]) == 0
    return out


@pytest.mark.slow
def test_case39_writes_the_model_and_three_fault_on_models_whose_origins_are_right(case39):
    names = sorted(p.name for p in case39.glob("ieee39*.net"))
    assert names == ["ieee39.net", "ieee39_fault_bus16.net", "ieee39_fault_bus21.net", "ieee39_fault_bus4.net",
                     "ieee39_keep.net", "ieee39_keep_fault_bus16.net"]
    text = (case39 / "ieee39.net").read_text()
    assert "`cvnlc generate power --case case39 -o " in text and "infinite bus (bus 39)" in text
    assert 'faults = "ieee39_fault_bus16.net, ieee39_fault_bus21.net, ieee39_fault_bus4.net"' in text
    system, symbols, f = _vector_field(case39 / "ieee39.net")
    assert [s.name for s in system.subsystems] == [f"G{b}" for b in range(30, 39)]   # bus 39 is the reference
    at_origin = {s: 0 for s in symbols}
    assert all(sp.nsimplify(fi.subs(at_origin)) == 0 for fi in f)      # an exact equilibrium
    # every coupling has its mirror: lossless lines, the two sides of one potential
    pairs = {(c.target, c.source) for c in system.couplings}
    assert pairs == {(b, a) for a, b in pairs} and len(pairs) == 72
    for path in sorted(case39.glob("*.net")):
        assert main(["check", str(path)]) == 0
    # the fault-on model: same states, the origin accelerates
    fault, fault_symbols, ff = _vector_field(case39 / "ieee39_fault_bus16.net")
    assert [s.name for s in fault.subsystems] == [s.name for s in system.subsystems]
    assert fault.strategy.options.get("system") == "fault_on"
    assert max(abs(float(fi.subs({s: 0 for s in fault_symbols}))) for fi in ff) > 1.0


def _independent_case39(fault_bus=None):
    """The case39 classical model built here from pandapower's internal Ybus, its load table and
    Pai's machine constants, without cvnl's importer: (buses, M, E, Y_red, P_m)."""
    import pandapower as pp
    import pandapower.networks as pn
    net = pn.case39()
    pp.runpp(net, numba=False)
    ybus = net._ppc["internal"]["Ybus"].toarray()
    lookup = net._pd2ppc_lookups["bus"]
    base = net.sn_mva
    v = np.zeros(ybus.shape[0], dtype=complex)
    for b in net.bus.index:
        v[lookup[b]] = net.res_bus.vm_pu[b] * np.exp(1j * np.radians(net.res_bus.va_degree[b]))
    y = ybus.copy()
    for k in net.load.index:
        node = lookup[net.load.bus[k]]
        y[node, node] += (net.res_load.p_mw[k] - 1j * net.res_load.q_mvar[k]) / base / abs(v[node]) ** 2
    gens = [(int(net.gen.bus[k]) + 1, lookup[net.gen.bus[k]], net.res_gen.p_mw[k], net.res_gen.q_mvar[k])
            for k in net.gen.index]
    gens += [(int(net.ext_grid.bus[k]) + 1, lookup[net.ext_grid.bus[k]], net.res_ext_grid.p_mw[k],
              net.res_ext_grid.q_mvar[k]) for k in net.ext_grid.index]
    gens.sort()
    h = {39: 500.0, 31: 30.3, 32: 35.8, 33: 28.6, 34: 26.0, 35: 34.8, 36: 26.4, 37: 24.3, 38: 34.5, 30: 42.0}
    xd = {39: 0.006, 31: 0.0697, 32: 0.0531, 33: 0.0436, 34: 0.132, 35: 0.05, 36: 0.049, 37: 0.057,
          38: 0.057, 30: 0.031}
    n, g = ybus.shape[0], len(gens)
    big = np.zeros((n + g, n + g), dtype=complex)
    big[:n, :n] = y
    e = np.zeros(g, dtype=complex)
    for k, (bus, node, p, q) in enumerate(gens):
        a = 1 / (1j * xd[bus])
        big[node, node] += a
        big[n + k, n + k] += a
        big[node, n + k] -= a
        big[n + k, node] -= a
        e[k] = v[node] + 1j * xd[bus] * np.conj((p + 1j * q) / base / v[node])
    inner = [k for k in range(n) if fault_bus is None or k != lookup[fault_bus - 1]]
    a, b = big[n:, n:], big[np.ix_(range(n, n + g), inner)]
    y_red = a - b @ np.linalg.solve(big[np.ix_(inner, inner)], b.T)
    buses = [bus for bus, *_ in gens]
    p_m = np.array([p for _, _, p, _ in gens]) / base
    return buses, np.array([2 * h[b] / (2 * math.pi * 60) for b in buses]), e, y_red, p_m


def _numpy_swing(buses, m, e, y_red, p_m, damping, reference):
    ref = buses.index(reference)
    free = [k for k in range(len(buses)) if k != ref]
    angle0, mag = np.angle(e), np.abs(e)

    def rhs(t, x):
        delta = angle0.copy()
        delta[free] += x[:len(free)]
        omega = x[len(free):]
        emf = mag * np.exp(1j * delta)
        p_e = np.real(emf * np.conj(y_red @ emf))
        acc = (p_m[free] - p_e[free]) / m[free] - damping * omega
        return np.concatenate([omega, acc])
    return rhs, [buses[k] for k in free]


def _simulate(rhs, x0, t_end):
    from scipy.integrate import solve_ivp
    sol = solve_ivp(rhs, (0, t_end), x0, rtol=1e-10, atol=1e-12, dense_output=True, method="DOP853")
    assert sol.success
    return sol.sol(np.linspace(0, t_end, 41))


@pytest.mark.slow
def test_case39_with_conductances_simulates_as_independent_swing_equations(case39):
    system, symbols, f = _vector_field(case39 / "ieee39_keep.net")
    model_rhs = sp.lambdify(symbols, f, "numpy")
    buses, m, e, y_red, p_m = _independent_case39()
    numpy_rhs, free = _numpy_swing(buses, m, e, y_red, p_m, 0.5, reference=39)
    assert [f"G{b}" for b in free] == [s.name for s in system.subsystems]
    names = [s.name for s in symbols]
    n = len(free)
    x0 = np.zeros(2 * n)
    x0[:n] = 0.2 * np.sin(np.arange(1, n + 1))          # angles off the operating point by up to 0.2 rad
    x0[n:] = 0.5 * np.cos(np.arange(1, n + 1))
    model_x0 = np.array([x0[free.index(int(s.split(".")[0][1:]))] if s.endswith(".delta")
                         else x0[n + free.index(int(s.split(".")[0][1:]))] for s in names])
    assert max(abs(v) for v in model_rhs(*np.zeros(2 * n))) < 1e-9          # the operating point
    assert np.max(np.abs(numpy_rhs(0, np.zeros(2 * n)))) < 1e-6            # ... of the independent model too
    reference = _simulate(numpy_rhs, x0, 1.0)
    ours = _simulate(lambda t, x: np.array(model_rhs(*x), dtype=float), model_x0, 1.0)
    for k, s in enumerate(names):
        bus = int(s.split(".")[0][1:])
        row = free.index(bus) + (0 if s.endswith(".delta") else n)
        assert np.max(np.abs(ours[k] - reference[row])) < 1e-5, s
    assert np.max(np.abs(reference[:n, -1] - x0[:n])) > 0.05          # the trajectories do move
    # the fault-on model's accelerating power at the origin is the independent fault-on network's
    fault, fsym, ff = _vector_field(case39 / "ieee39_keep_fault_bus16.net")
    _, _, _, y_fault, _ = _independent_case39(fault_bus=16)
    fault_rhs, _ = _numpy_swing(buses, m, e, y_fault, p_m, 0.5, reference=39)
    expected = fault_rhs(0, np.zeros(2 * n))[n:]
    got = {s.name: float(fi.subs({x: 0 for x in fsym})) for s, fi in zip(fsym, ff) if s.name.endswith(".omega")}
    for k, bus in enumerate(free):
        assert abs(got[f"G{bus}.omega"] - expected[k]) < 1e-5 * max(1.0, abs(expected[k]))


@pytest.mark.slow
def test_case9_and_a_matpower_file_with_its_own_machine_table(tmp_path):
    assert main(["generate", "power", "--case", "case9", "-o", str(tmp_path / "ieee9.net")]) == 0
    assert sorted(p.name for p in tmp_path.glob("*.net")) == ["ieee9.net", "ieee9_fault_bus4.net",
                                                              "ieee9_fault_bus6.net", "ieee9_fault_bus8.net"]
    system, symbols, f = _vector_field(tmp_path / "ieee9.net")
    assert [s.name for s in system.subsystems] == ["G2", "G3"]        # G1 (largest H) is the infinite bus
    assert all(sp.nsimplify(fi.subs({s: 0 for s in symbols})) == 0 for fi in f)
    # a 5-bus MATPOWER case with 4 machines, machine data from a CSV: 3 subsystems
    (tmp_path / "grid5.m").write_text(GRID5)
    (tmp_path / "grid5.csv").write_text("bus,H,xd_prime\n1,50,0.01\n2,4.5,0.2\n3,3.2,0.25\n5,6,0.15\n")
    out = tmp_path / "grid5.net"
    assert main(["generate", "power", "--case", str(tmp_path / "grid5.m"), "--machines", str(tmp_path / "grid5.csv"),
                 "--faults", "4", "-o", str(out)]) == 0
    system, symbols, f = _vector_field(out)
    assert [s.name for s in system.subsystems] == ["G2", "G3", "G5"]
    assert all(sp.nsimplify(fi.subs({s: 0 for s in symbols})) == 0 for fi in f)
    assert main(["check", str(out)]) == 0 and main(["check", str(tmp_path / "grid5_fault_bus4.net")]) == 0
    assert "--machines" in out.read_text() and "grid5.csv" in out.read_text()


GRID5 = """function mpc = grid5
mpc.version = '2';
mpc.baseMVA = 100;
mpc.bus = [
  1 3 0   0   0 0 1 1.04 0 230 1 1.1 0.9;
  2 2 0   0   0 0 1 1.02 0 230 1 1.1 0.9;
  3 2 0   0   0 0 1 1.01 0 230 1 1.1 0.9;
  4 1 150 40  0 0 1 1    0 230 1 1.1 0.9;
  5 2 60  20  0 0 1 1.0  0 230 1 1.1 0.9;
];
mpc.gen = [
  1 0   0 300 -300 1.04 100 1 400 0 0 0 0 0 0 0 0 0 0 0 0;
  2 80  0 300 -300 1.02 100 1 400 0 0 0 0 0 0 0 0 0 0 0 0;
  3 60  0 300 -300 1.01 100 1 400 0 0 0 0 0 0 0 0 0 0 0 0;
  5 40  0 300 -300 1.0  100 1 400 0 0 0 0 0 0 0 0 0 0 0 0;
];
mpc.branch = [
  1 4 0.01 0.08 0.02 250 250 250 0 0 1 -360 360;
  2 4 0.01 0.10 0.02 250 250 250 0 0 1 -360 360;
  3 4 0.02 0.12 0.02 250 250 250 0 0 1 -360 360;
  4 5 0.01 0.09 0.02 250 250 250 0 0 1 -360 360;
  2 3 0.02 0.15 0.02 250 250 250 0 0 1 -360 360;
];
"""


def test_a_missing_case_file_and_bad_options_exit_3_before_pandapower_loads(tmp_path, capsys):
    import sys
    code = main(["generate", "power", "--case", str(tmp_path / "nowhere.m"), "-o", str(tmp_path / "m.net")])
    assert code == 3 and "no such case file" in capsys.readouterr().err
    assert main(["generate", "power", "--case", "case39"]) == 3          # several files: -o is needed
    assert "needs -o" in capsys.readouterr().err
    assert main(["generate", "vdp", "--case", "case39", "-o", str(tmp_path / "m.net")]) == 3
    assert main(["generate", "power", "--case", "case39", "--faults", "16;21", "-o", str(tmp_path / "m.net")]) == 3
    assert main(["generate", "power", "-o", str(tmp_path / "m.net")]) == 3   # neither --subsystems nor --case
    assert "--subsystems is required" in capsys.readouterr().err
    # pandapower loads only when a case is read: the other commands do not pay its import time
    import subprocess
    probe = ("import sys, cvnl_lang.cli, cvnl_lang.commands.generate, cvnl_lang.generate.case_import; "
             "print('pandapower' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True).stdout.strip() == "False"


@pytest.mark.slow
def test_bad_cases_exit_3_with_a_message(tmp_path, capsys):
    import pandapower as pp
    import pandapower.networks as pn

    def generate(*args):
        code = main(["generate", "power", *args, "-o", str(tmp_path / "m.net")])
        return code, capsys.readouterr().err

    code, err = generate("--case", "case_no_such_grid")
    assert code == 3 and "unknown case" in err
    code, err = generate("--case", "case39", "--faults", "16,99")
    assert code == 3 and "no bus 99" in err
    code, err = generate("--case", "case39", "--reference", "5")
    assert code == 3 and "no machine at bus 5" in err
    empty = pp.create_empty_network()
    a, b = pp.create_bus(empty, 110), pp.create_bus(empty, 110)
    pp.create_line(empty, a, b, 10, "149-AL1/24-ST1A 110.0")
    pp.create_load(empty, b, 10)
    pp.to_json(empty, str(tmp_path / "nogen.json"))
    code, err = generate("--case", str(tmp_path / "nogen.json"))
    assert code == 3 and "no generators" in err
    heavy = pn.case9()
    heavy.load["p_mw"] *= 25
    pp.to_json(heavy, str(tmp_path / "heavy.json"))
    (tmp_path / "short.csv").write_text("bus,H,xd_prime\n1,23.64,0.0608\n2,6.4,0.1198\n")
    code, err = generate("--case", "case9", "--machines", str(tmp_path / "short.csv"))
    assert code == 3 and "buses 3" in err
    code, err = generate("--case", str(tmp_path / "heavy.json"))
    assert code == 3 and "does not converge" in err
    assert not (tmp_path / "m.net").exists()
