"""Machine constants of the classical model (inertia H, transient reactance x'_d) for imported cases.

Power-flow case files (MATPOWER, pandapower) carry no dynamic data, so the constants come from a
documented table per case, keyed by the case's bus number of the machine, or from a CSV file the
user gives (`--machines FILE.csv`, columns bus,H,xd_prime). H is in seconds and x'_d in per unit,
both on the 100 MVA system base of the cases.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class MachineTable:
    source: str                          # where the numbers come from, for the file's header
    constants: dict[int, tuple[str, str]]   # bus -> (H in s, x'_d in pu), exact decimal text as published
    system: str = ""                     # the grid it describes, for the header


# The New England 10-machine system. Machine numbering and buses as in the usual one-line diagram
# (machine 1 at bus 39 is the equivalent of the rest of the interconnection, machine 10 at bus 30).
IEEE39 = MachineTable(
    source=("M. A. Pai, Energy Function Analysis for Power System Stability (Kluwer, 1989), data of the "
            "10-machine New England system, after T. Athay, R. Podmore, S. Virmani, 'A practical method for the "
            "direct analysis of transient stability', IEEE Trans. PAS-98(2), 1979; H in s and x'_d in pu on 100 MVA "
            "(machines 1, 2, 4, 5, 7 and 10 agree with OpenIPSL's NewEngland39 machine records, PESTR18, after "
            "conversion from their machine bases to 100 MVA)"),
    constants={39: ("500.0", "0.006"), 31: ("30.3", "0.0697"), 32: ("35.8", "0.0531"), 33: ("28.6", "0.0436"),
               34: ("26.0", "0.132"), 35: ("34.8", "0.05"), 36: ("26.4", "0.049"), 37: ("24.3", "0.057"),
               38: ("34.5", "0.057"), 30: ("42.0", "0.031")},
    system="the IEEE 39-bus New England system")

# The WSCC 3-machine 9-bus system (MATPOWER's case9 keeps the generator numbering: machine k at bus k).
WSCC9 = MachineTable(
    source=("P. M. Anderson, A. A. Fouad, Power System Control and Stability (Iowa State Univ. Press, 1977), "
            "Table 2.1 (WSCC 3-machine 9-bus system); H in s and x'_d in pu on 100 MVA"),
    constants={1: ("23.64", "0.0608"), 2: ("6.4", "0.1198"), 3: ("3.01", "0.1813")},
    system="the WSCC 3-machine 9-bus system")

TABLES = {"case39": IEEE39, "case9": WSCC9}


class MachineDataError(ValueError):
    """Machine data that cannot be read or does not cover the case's machines."""


def read_machine_csv(path: Path) -> MachineTable:
    """A table from a CSV file with a header row bus,H,xd_prime (further columns are ignored)."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as e:
        raise MachineDataError(f"cannot read the machine data {path}: {e.strerror or e}") from None
    rows = list(csv.DictReader(text.splitlines()))
    need = {"bus", "H", "xd_prime"}
    if not rows or not need <= set(rows[0]):
        raise MachineDataError(f"{path}: a machine table needs a header row with the columns bus,H,xd_prime")
    constants: dict[int, tuple[str, str]] = {}
    for line, row in enumerate(rows, start=2):
        try:
            bus = int(row["bus"])
            h, xd = (_positive(row[k]) for k in ("H", "xd_prime"))
        except (TypeError, ValueError):
            raise MachineDataError(f"{path}:{line}: bus must be an integer and H, xd_prime positive numbers, "
                                   f"not {row['bus']!r}, {row['H']!r}, {row['xd_prime']!r}") from None
        if bus in constants:
            raise MachineDataError(f"{path}:{line}: bus {bus} is listed twice")
        constants[bus] = (h, xd)
    return MachineTable(source=f"the table {path.name} given with --machines", constants=constants)


def _positive(text: str) -> str:
    value = float(text)
    if not value > 0 or value == float("inf"):
        raise ValueError(text)
    return text.strip()
