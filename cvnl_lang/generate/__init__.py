"""Generators of large `.net` models: random reversed Van der Pol networks and power networks, and
real grids imported from power-flow cases (`case_import.case_networks`, which loads pandapower lazily).

Public API::

    vdp_network(subsystems, seed=0, density=3, strength=Fraction(1, 10), neural=False, name=None) -> str
    power_network(subsystems, seed=0, degree=2, line_max=Fraction(1, 5), neural=False, name=None) -> str
    vdp_couplings(subsystems, seed, density, strength) -> list[(i, j, Fraction)]
    case_import.case_networks(case, out, conductances="drop", faults=None, ...) -> [(path, text)]

The text uses the stdlib templates (``oscillators.VanDerPol``, ``power.SwingMachine``,
``couplings.Bilinear``/``Sinusoidal``) and an edge list instead of an n x n matrix, so a
1000-subsystem model stays a few thousand lines. Every number is an exact decimal drawn from a
seeded ``random.Random``: the same arguments give byte-identical text.
"""
from __future__ import annotations

from .power import power_network
from .vdp import vdp_couplings, vdp_network

__all__ = ["vdp_network", "vdp_couplings", "power_network"]
