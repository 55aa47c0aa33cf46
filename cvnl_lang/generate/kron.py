"""Network algebra of the classical machine model: internal EMFs, the extended admittance matrix,
Kron reduction and bolted faults (numpy only, no pandapower).

The classical model puts each machine's EMF E_i behind its transient reactance x'_d on a new
internal node; loads are constant admittances on their buses. Every network bus then carries no
injected current, so the bus voltages follow from the internal ones and eliminating the buses
(Kron reduction) leaves I = Y_red E on the internal nodes alone.
"""
from __future__ import annotations

import numpy as np


class NetworkError(ValueError):
    """The network cannot be reduced (a part without a machine, a singular network)."""


def internal_emfs(v_terminal: np.ndarray, s_machine: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """E_i = V_i + j x'_d,i I_i with I_i = conj(S_i / V_i): the EMF behind x'_d that delivers the
    power flow's S_i = P_i + j Q_i (per unit) at the terminal voltage V_i."""
    current = np.conj(s_machine / v_terminal)
    return v_terminal + 1j * xd * current


def load_admittances(v_bus: np.ndarray, s_load: np.ndarray) -> np.ndarray:
    """y = (P - jQ) / |V|^2 per bus: the constant admittance that draws S = P + jQ at V."""
    return np.conj(s_load) / np.abs(v_bus) ** 2


def extended_admittance(ybus: np.ndarray, y_load: np.ndarray, machine_bus: list[int],
                        xd: np.ndarray) -> np.ndarray:
    """The admittance matrix of buses 0..nb-1 and internal nodes nb..nb+ng-1: Ybus, plus each
    load's admittance on its bus, plus 1 / (j x'_d) between each machine's bus and its internal node."""
    nb, ng = ybus.shape[0], len(machine_bus)
    y = np.zeros((nb + ng, nb + ng), dtype=complex)
    y[:nb, :nb] = ybus
    y[np.arange(nb), np.arange(nb)] += y_load
    for g, (bus, x) in enumerate(zip(machine_bus, xd)):
        link = 1.0 / (1j * x)
        node = nb + g
        y[bus, bus] += link
        y[node, node] += link
        y[bus, node] -= link
        y[node, bus] -= link
    return y


def kron_reduce(y: np.ndarray, keep: list[int], grounded: list[int] = ()) -> np.ndarray:
    """Y_kk - Y_ke Y_ee^-1 Y_ek: the admittance seen at the nodes `keep` once every other node is
    eliminated. Nodes in `grounded` are held at zero voltage (a bolted fault): their rows and columns
    go before the elimination, since a node at 0 V sends no current through its column."""
    keep = list(keep)
    gone = set(keep) | set(grounded)
    elim = [k for k in range(y.shape[0]) if k not in gone]
    y_kk = y[np.ix_(keep, keep)]
    if not elim:
        return y_kk.copy()
    y_ke, y_ee, y_ek = y[np.ix_(keep, elim)], y[np.ix_(elim, elim)], y[np.ix_(elim, keep)]
    # a bus cut off from every machine (or a network with a floating part) makes Y_ee singular
    if np.linalg.cond(y_ee) > 1e12:
        raise NetworkError("the network has a part that no machine or load holds (the admittance matrix "
                           "of the eliminated buses is singular)")
    return y_kk - y_ke @ np.linalg.solve(y_ee, y_ek)


def electrical_power(y_red: np.ndarray, emf: np.ndarray) -> np.ndarray:
    """P_e,i = Re(E_i conj(sum_j Y_ij E_j)), every term of the reduced network."""
    return np.real(emf * np.conj(y_red @ emf))


def lossless_power(y_red: np.ndarray, emf: np.ndarray) -> np.ndarray:
    """P_e,i with the conductances dropped: sum_{j != i} |E_i| |E_j| B_ij sin(delta_i - delta_j)."""
    mag, ang = np.abs(emf), np.angle(emf)
    b = np.imag(y_red).copy()
    np.fill_diagonal(b, 0.0)
    return mag * ((b * np.sin(ang[:, None] - ang[None, :])) @ mag)
