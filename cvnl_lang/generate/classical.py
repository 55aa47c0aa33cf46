"""The classical machine model of a solved case: swing equations in deviation coordinates.

Each machine i: EMF E_i (constant magnitude) behind x'_d, rotor angle delta_i, speed deviation
omega_i (rad/s), M_i = 2 H_i / (2 pi f), D_i = rate * M_i, and

    M_i omega_i' = P_m,i - P_e,i(delta) - D_i omega_i,
    P_e,i = sum_j |E_i| |E_j| (B_ij sin(delta_i - delta_j) + G_ij cos(delta_i - delta_j))

on the network reduced to the internal nodes (Y_red = G + jB). One machine, the reference, is an
infinite bus: its angle stays at its operating value. The terms of machine i split into its term to
the reference (depends on delta_i alone: the subsystem's own restoring term) and one term per other
machine (a coupling). With conductances dropped every G_ij, G_ii included, is left out, and P_m,i is
the kept model's P_e,i at the operating point, so the power flow's angles stay an equilibrium.

A fault-on network (a bolted fault at bus k: bus k grounded before the reduction) gives the same
terms with its own Y_red^f plus the constant accelerating power P_m,i - P_e,i^f(delta*), where
P_m,i and delta* are the pre-fault model's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .case import CaseError, GridCase
from .kron import (NetworkError, electrical_power, extended_admittance, internal_emfs, kron_reduce, load_admittances,
                   lossless_power)
from .machines import MachineTable

CONDUCTANCES = ("drop", "keep")


@dataclass(frozen=True)
class Machine:
    name: str        # subsystem name, G<bus>
    bus: int
    h: str           # exact decimal text of the table
    xd: str
    emf: complex     # E_i from the power flow
    p: float         # the power flow's P_g, per unit


@dataclass
class SwingNetwork:
    """One network state's terms, indexed by the machines of ClassicalModel.machines (reference last)."""
    y_red: np.ndarray
    p_e: np.ndarray          # P_e,i at the operating point, of the kept terms
    accelerating: np.ndarray  # P_m,i - p_e (zero for the pre-fault network)


@dataclass
class ClassicalModel:
    case: GridCase
    machines: list[Machine]       # the modelled machines first, the reference machine last
    table: MachineTable
    conductances: str
    f_hz: float
    prefault: SwingNetwork
    faults: dict                  # bus -> SwingNetwork
    p_m: np.ndarray               # mechanical power of the kept model, per machine

    @property
    def reference(self) -> Machine:
        return self.machines[-1]

    def inertia(self, h: str) -> float:
        return 2.0 * float(h) / (2.0 * math.pi * self.f_hz)


def reference_machine(case: GridCase, table: MachineTable, reference_bus: int | None) -> int:
    """Index into case.machines of the infinite bus: the given bus, or the machine of largest H."""
    if reference_bus is not None:
        hits = [k for k, m in enumerate(case.machines) if m.bus == reference_bus]
        if not hits:
            raise CaseError(f"--reference {reference_bus}: {case.label} has no machine at bus {reference_bus} "
                            f"(machines at buses {', '.join(str(m.bus) for m in case.machines)})")
        return hits[0]
    return max(range(len(case.machines)), key=lambda k: (float(table.constants[case.machines[k].bus][0]),
                                                         -k))


def build_model(case: GridCase, table: MachineTable, conductances: str = "drop", faults: list[int] = (),
                reference_bus: int | None = None) -> ClassicalModel:
    if conductances not in CONDUCTANCES:
        raise CaseError(f"conductances must be one of {', '.join(CONDUCTANCES)}")
    if len(case.machines) < 2:
        raise CaseError(f"{case.label} has {len(case.machines)} machine: the model needs an infinite bus and at "
                        "least one machine that swings against it")
    buses = [m.bus for m in case.machines]
    doubled = sorted({b for b in buses if buses.count(b) > 1})
    if doubled:
        raise CaseError(f"{case.label} has several machines on bus {doubled[0]}: a machine table keyed by bus "
                        "cannot tell them apart")
    missing = [b for b in buses if b not in table.constants]
    if missing:
        raise CaseError(f"no machine constants (H, x'_d) for the machines at buses {', '.join(map(str, missing))} "
                        f"of {case.label} in {table.source}; give --machines FILE.csv (columns bus,H,xd_prime)")
    fault_nodes = [case.node_of_bus(b) for b in faults]
    ref = reference_machine(case, table, reference_bus)
    order = [k for k in range(len(case.machines)) if k != ref] + [ref]
    ordered = [case.machines[k] for k in order]
    xd = np.array([float(table.constants[m.bus][1]) for m in ordered])
    v_terminal = np.array([case.v_bus[m.node] for m in ordered])
    emf = internal_emfs(v_terminal, np.array([m.s for m in ordered]), xd)
    machines = [Machine(f"G{m.bus}", m.bus, *table.constants[m.bus], complex(e), float(m.s.real))
                for m, e in zip(ordered, emf)]

    y_ext = extended_admittance(case.ybus, load_admittances(case.v_bus, case.s_load), [m.node for m in ordered], xd)
    nb = case.ybus.shape[0]
    internal = list(range(nb, nb + len(ordered)))
    power = lossless_power if conductances == "drop" else electrical_power
    try:
        y_pre = kron_reduce(y_ext, internal)
        _check_currents(y_pre, emf, v_terminal, xd, case.label)
        p_m = power(y_pre, emf)
        prefault = SwingNetwork(y_pre, p_m, np.zeros(len(ordered)))
        fault_networks = {}
        for bus, node in zip(faults, fault_nodes):
            y_f = kron_reduce(y_ext, internal, grounded=[node])
            p_f = power(y_f, emf)
            fault_networks[bus] = SwingNetwork(y_f, p_f, p_m - p_f)
    except NetworkError as e:
        raise CaseError(f"{case.label}: {e}") from None
    return ClassicalModel(case, machines, table, conductances, case.f_hz, prefault, fault_networks, p_m)


def _check_currents(y_red, emf, v_terminal, xd, label) -> None:
    """The reduced network must give back each machine's power-flow current (E - V) / (j x'_d):
    the proof that the reduction, the loads and the EMFs describe the solved case."""
    expected = (emf - v_terminal) / (1j * xd)
    error = float(np.max(np.abs(y_red @ emf - expected)))
    if error > 1e-6:
        raise CaseError(f"{label}: the reduced network does not reproduce the power flow's machine currents "
                        f"(largest error {error:.3g} pu)")


def largest_terms(model: ClassicalModel) -> dict:
    """The reduced network's largest off-diagonal |B| and |G| and their ratio (what --conductances drop leaves out)."""
    y = model.prefault.y_red
    off = ~np.eye(y.shape[0], dtype=bool)
    b, g = np.abs(y.imag[off]), np.abs(y.real[off])
    ratio = np.where(b > 0, g / np.where(b > 0, b, 1), np.inf)
    return {"max_b": float(b.max()), "max_g": float(g.max()), "max_g_over_b": float(ratio.max()),
            "max_gii": float(np.abs(np.diag(y.real)).max())}
