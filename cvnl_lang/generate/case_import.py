"""`cvnlc generate power --case CASE`: a real grid's classical model and its fault-on models as `.net` texts.

    case_networks(case, out, ...) -> [(path, text), ...]   # the model first, then one file per fault

Data flows one way: case.load_case (pandapower: network, power flow) -> machines (H, x'_d) ->
classical.build_model (EMFs, Kron reduction, faults) -> case_text.CaseText (the texts).
"""
from __future__ import annotations

import re
from decimal import Decimal
from pathlib import Path

from .case import CaseError, is_case_file, load_case
from .classical import build_model
from .machines import TABLES, MachineDataError, MachineTable, read_machine_csv

# default self-clearing faults of the bundled cases, by the case's bus numbers
DEFAULT_FAULTS = {"case39": [16, 21, 4], "case9": [8, 6, 4]}
DEFAULT_DAMPING_RATE = Decimal("0.5")


def case_networks(case: str, out: Path, conductances: str = "drop", faults: list[int] | None = None,
                  reference: int | None = None, machines: Path | None = None,
                  damping_rate: Decimal = DEFAULT_DAMPING_RATE, name: str | None = None) -> list[tuple[Path, str]]:
    """The model (first) and its fault-on models, each with the path it is written to. ValueError
    (CaseError, MachineDataError) for every input the model cannot be built from."""
    if damping_rate <= 0:
        raise CaseError("--damping-rate must be positive")
    name = name or _name_from(out)
    grid = load_case(case)
    table = _table(case, grid, machines)
    fault_buses = list(DEFAULT_FAULTS.get(case, []) if faults is None else faults)
    if len(set(fault_buses)) != len(fault_buses):
        raise CaseError("--faults lists a bus twice")
    model = build_model(grid, table, conductances, fault_buses, reference)
    command = _command(case, out, conductances, faults, reference, machines, damping_rate, name)
    from .case_text import CaseText
    texts = CaseText(model, name, command, damping_rate)
    fault_paths = [out.with_name(f"{out.stem}_fault_bus{bus}.net") for bus in fault_buses]
    files = [(out, texts.main([p.name for p in fault_paths]))]
    files += [(p, texts.fault(bus)) for p, bus in zip(fault_paths, fault_buses)]
    return files


def _table(case: str, grid, machines: Path | None) -> MachineTable:
    """The machine constants: the user's CSV, else the bundled case's table. A file gets a bundled
    table only when its name says which (case39.m) and its machines sit on exactly that table's buses."""
    if machines is not None:
        return read_machine_csv(machines)
    key = Path(case).stem.lower() if is_case_file(case) else case
    table = TABLES.get(key)
    if table is None or (is_case_file(case) and sorted(m.bus for m in grid.machines) != sorted(table.constants)):
        known = ", ".join(TABLES)
        raise MachineDataError(f"no machine constants (H, x'_d) for {grid.label}: the bundled tables cover {known}; "
                               "give --machines FILE.csv with the columns bus,H,xd_prime")
    return table


def _name_from(out: Path) -> str:
    stem = re.sub(r"\W", "_", out.stem)
    return stem if re.fullmatch(r"[A-Za-z_]\w*", stem) else f"grid_{stem}"


def _command(case, out, conductances, faults, reference, machines, damping_rate, name) -> str:
    parts = ["cvnlc generate power --case", case]
    if conductances != "drop":
        parts += ["--conductances", conductances]
    if faults is not None:
        parts += ["--faults", ",".join(map(str, faults)) if faults else "none"]
    if reference is not None:
        parts += ["--reference", str(reference)]
    if machines is not None:
        parts += ["--machines", str(machines)]
    if damping_rate != DEFAULT_DAMPING_RATE:
        parts += ["--damping-rate", str(damping_rate)]
    if name != _name_from(out):
        parts += ["--name", name]
    return " ".join(parts + ["-o", str(out)])
