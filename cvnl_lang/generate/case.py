"""A power-flow case through pandapower: its network (Ybus), its operating point and its machines.

`load_case("case39")` (a case pandapower ships) or `load_case("grid.m")` (a MATPOWER file) or
`load_case("grid.json")` (a pandapower file) runs the case's power flow (`pandapower.runpp`) and
returns a GridCase: the bus admittance matrix from pandapower's own model of the lines and
transformers (`makeYbus` of its internal case), the solved bus voltages, each bus's demand that is
not a machine (becomes a constant admittance), and the synchronous machines (every in-service
`gen` and `ext_grid`) with their power-flow output. pandapower is imported here only, so the other
commands do not pay its import time.

Every failure the user can cause (a missing or unreadable file, no machines, a power flow that does
not converge, elements this model cannot represent) raises CaseError with a message for the user.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CASE_SUFFIXES = (".m", ".mat", ".json")
# MATPOWER files carry no system frequency; the IEEE cases are 60 Hz systems
MATPOWER_F_HZ = 60.0
# pandapower's Ybus must reproduce its own power flow's bus injections to this (per unit)
CONSISTENCY_PU = 1e-6
# elements that carry power in ways the classical model of machines, lines and loads cannot
UNSUPPORTED = ("dcline", "tcsc", "svc", "ssc", "vsc", "line_dc", "bus_dc")


class CaseError(ValueError):
    """A case the classical model cannot be built from; the message is for the user."""


@dataclass(frozen=True)
class CaseMachine:
    bus: int            # the case's bus number (MATPOWER numbering where the case has it)
    node: int           # row of the bus in GridCase.ybus
    kind: str           # "gen" or "ext_grid" (pandapower's element)
    s: complex          # P + jQ delivered in the power flow, per unit on the system base


@dataclass
class GridCase:
    label: str                  # "case39" or the file's name
    origin: str                 # where the data came from, for the header
    base_mva: float
    f_hz: float
    bus_numbers: list[int]      # node -> the case's bus number
    bus_nodes: dict             # the case's bus number -> node (fused buses share one)
    ybus: np.ndarray            # dense complex, per unit
    v_bus: np.ndarray           # solved complex bus voltages, per unit
    s_load: np.ndarray          # per node, the demand P + jQ that is not a machine (loads, static generators)
    machines: list[CaseMachine]
    power_flow: dict = field(default_factory=dict)   # algorithm, iterations, tolerance, mismatch

    def node_of_bus(self, bus: int) -> int:
        if bus not in self.bus_nodes:
            raise CaseError(f"{self.label} has no bus {bus} (its buses are {_ranges(sorted(self.bus_nodes))})")
        return self.bus_nodes[bus]


def is_case_file(case: str) -> bool:
    return case.lower().endswith(CASE_SUFFIXES) or os.sep in case or "/" in case


def load_case(case: str) -> GridCase:
    """The case named `case` (a pandapower network name or a file path), its power flow solved."""
    import warnings
    with warnings.catch_warnings():
        # pandapower's and pandas' deprecation notices about their own internals are nothing the user can act on
        warnings.simplefilter("ignore")
        return _load_case(case)


def _load_case(case: str) -> GridCase:
    net, label, origin, f_hz = _read(case)
    import pandapower as pp
    _check_supported(net, label)
    machines_in_service = int(net.gen.in_service.sum()) + int(net.ext_grid.in_service.sum())
    if machines_in_service == 0:
        raise CaseError(f"{label} has no generators in service (no `gen` or `ext_grid`): the classical model "
                        "needs synchronous machines")
    try:
        pp.runpp(net, numba=False)
    except pp.LoadflowNotConverged:
        raise CaseError(f"the power flow of {label} does not converge (pandapower runpp, Newton-Raphson, "
                        f"{net._options.get('max_iteration', '?')} iterations, tolerance "
                        f"{net._options.get('tolerance_mva', '?')} MVA): the case has no operating point "
                        "to build the model around") from None
    except Exception as e:   # pandapower raises many kinds for malformed cases; all are the case's fault
        raise CaseError(f"pandapower cannot solve the power flow of {label}: {type(e).__name__}: {e}") from None
    return _grid_case(net, label, origin, f_hz, matpower=is_case_file(case) and not case.lower().endswith(".json"))


def _read(case: str):
    """(pandapower net, label, origin text, system frequency)."""
    if is_case_file(case):
        path = Path(case)
        if not path.is_file():
            raise CaseError(f"no such case file: {case}")
        suffix = path.suffix.lower()
        if suffix not in CASE_SUFFIXES:
            raise CaseError(f"{case}: a case file is a MATPOWER .m or .mat file or a pandapower .json file")
        import pandapower as pp
        from pandapower.converter.matpower import from_mpc
        try:
            if suffix == ".json":
                net = pp.from_json(str(path))
                f_hz = float(net.f_hz)
            else:
                net = from_mpc(str(path), f_hz=MATPOWER_F_HZ)
                f_hz = MATPOWER_F_HZ
        except Exception as e:   # the readers raise anything from KeyError to parse errors on bad files
            raise CaseError(f"cannot read the case file {case}: {type(e).__name__}: {e}") from None
        kind = "pandapower file" if suffix == ".json" else "MATPOWER file"
        return net, path.name, f"the {kind} {case} (read by pandapower {pp.__version__})", f_hz
    import pandapower as pp
    import pandapower.networks as pn
    maker = getattr(pn, case, None) if re.fullmatch(r"case\w+", case) else None
    if not callable(maker):
        raise CaseError(f"unknown case {case!r}: give a case that pandapower ships (case9, case39, ...) or a "
                        "MATPOWER .m / pandapower .json file")
    net = maker()
    return net, case, f"pandapower {pp.__version__}, pandapower.networks.{case}()", float(net.f_hz)


def _check_supported(net, label: str) -> None:
    for table in UNSUPPORTED:
        if table in net and len(net[table]) and bool(net[table].get("in_service", True).any()):
            raise CaseError(f"{label} has {table} elements, which the classical machine model cannot represent")


def _grid_case(net, label: str, origin: str, f_hz: float, matpower: bool) -> GridCase:
    from pandapower.pypower.makeYbus import makeYbus
    ppc = net._ppc
    ybus_all = makeYbus(ppc["baseMVA"], ppc["bus"], ppc["branch"])[0].toarray()
    base = float(ppc["baseMVA"])
    lookup = net._pd2ppc_lookups["bus"]
    served = net.bus.index[net.bus.in_service & net.res_bus.vm_pu.notna()]
    nodes = sorted({int(lookup[b]) for b in served})     # ppc buses in service (switches may fuse pandapower buses)
    position = {n: k for k, n in enumerate(nodes)}
    numbers = _bus_numbers(net, matpower)
    bus_numbers: list = [None] * len(nodes)
    bus_nodes = {}
    v = np.zeros(len(nodes), dtype=complex)
    s_injected = np.zeros(len(nodes), dtype=complex)
    for b in served:
        k = position[int(lookup[b])]
        if bus_numbers[k] is None:      # a fused bus is named by its first pandapower bus
            bus_numbers[k] = numbers[b]
        bus_nodes[numbers[b]] = k
        v[k] = net.res_bus.vm_pu[b] * np.exp(1j * np.deg2rad(net.res_bus.va_degree[b]))
        # res_bus reports demand (consumption positive); a fused bus's demand adds up
        s_injected[k] -= (net.res_bus.p_mw[b] + 1j * net.res_bus.q_mvar[b]) / base
    ybus = ybus_all[np.ix_(nodes, nodes)]
    mismatch = float(np.max(np.abs(v * np.conj(ybus @ v) - s_injected)))
    if mismatch > CONSISTENCY_PU:
        raise CaseError(f"{label}: pandapower's bus admittance matrix does not reproduce its own power flow "
                        f"(largest mismatch {mismatch:.3g} pu): an element this model does not read carries power")
    machines = []
    for kind, table, result in (("gen", net.gen, net.res_gen), ("ext_grid", net.ext_grid, net.res_ext_grid)):
        for idx in table.index[table.in_service.astype(bool)]:
            bus = int(table.bus[idx])
            s = (result.p_mw[idx] + 1j * result.q_mvar[idx]) / base
            machines.append(CaseMachine(numbers[bus], position[int(lookup[bus])], kind, complex(s)))
    machines.sort(key=lambda m: (m.bus, m.kind))
    s_machines = np.zeros(len(nodes), dtype=complex)
    for m in machines:
        s_machines[m.node] += m.s
    power_flow = {"algorithm": str(net._options.get("algorithm", "nr")),
                  "iterations": int(ppc.get("iterations", -1)),
                  "tolerance_mva": float(net._options.get("tolerance_mva", float("nan"))),
                  "mismatch_pu": mismatch}
    return GridCase(label, origin, base, f_hz, bus_numbers, bus_nodes, ybus, v, s_machines - s_injected, machines, power_flow)


def _bus_numbers(net, matpower: bool) -> dict:
    """pandapower bus index -> the case's bus number. pandapower's MATPOWER reader makes each bus's index
    its MATPOWER number less 1; its bundled IEEE cases name each bus by its MATPOWER number; other
    networks are numbered by their names where those are distinct integers, else by the index."""
    index = {int(b): int(b) for b in net.bus.index}
    if matpower:
        return {b: b + 1 for b in index}
    names = {}
    for b, name in net.bus.name.items():
        try:
            number = int(name)
        except (TypeError, ValueError):
            return index
        if float(name) != number:
            return index
        names[int(b)] = number
    return names if len(set(names.values())) == len(names) else index


def _ranges(numbers: list[int]) -> str:
    """1, 2, 3, 5 -> '1-3, 5'."""
    out, start = [], None
    for k, n in enumerate(numbers):
        if start is None:
            start = n
        if k + 1 == len(numbers) or numbers[k + 1] != n + 1:
            out.append(str(start) if start == n else f"{start}-{n}")
            start = None
    return ", ".join(out)
