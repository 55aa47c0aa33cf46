"""`cvnlc generate vdp|power --subsystems N --seed S -o FILE.net`: write a large generated model.

`cvnlc generate power --case case39 -o FILE.net` imports a real grid instead (a case pandapower ships,
or a MATPOWER .m / pandapower .json file): its classical machine model, and beside it one fault-on
model per fault (cvnl_lang/generate/case_import.py)."""
from __future__ import annotations

import sys
from fractions import Fraction
from pathlib import Path

from cvnl_lang.commands.argtypes import int_in

HELP = "write a generated network model (random Van der Pol or power network)"


def _decimal(text: str) -> Fraction:
    """An exact decimal from the command line (parsed as a decimal literal, never evaluated)."""
    import argparse
    import re
    if not re.fullmatch(r"\d+(\.\d+)?", text):
        raise argparse.ArgumentTypeError(f"not a plain decimal: {text!r}")
    return Fraction(text)


def add_arguments(p) -> None:
    p.add_argument("family", choices=["vdp", "power"], help="vdp: reversed Van der Pol oscillators "
                   "with bilinear couplings; power: swing-equation machines with sinusoidal lines")
    p.add_argument("--subsystems", "-n", type=int_in(1), help="number of subsystems (required without --case)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--density", type=int_in(1), default=3,
                   help="vdp: fewer than DENSITY couplings into each subsystem (default 3, as the paper)")
    p.add_argument("--strength", type=_decimal, default=Fraction(1, 10),
                   help="vdp: largest |M_ij|, a multiple of 0.01 (default 0.1)")
    p.add_argument("--degree", type=int, default=2,
                   help="power: lines per machine, a ring plus DEGREE-2 random chords (default 2)")
    p.add_argument("--line-max", type=_decimal, default=Fraction(1, 5),
                   help="power: largest line coefficient (default 0.2)")
    p.add_argument("--damping", type=_decimal, default=Fraction(1),
                   help="power: multiply every machine's damping by this (e.g. 0.2: lightly damped; default 1)")
    p.add_argument("--q", choices=["identity", "network"], default="identity",
                   help="Q of the quadratic candidates: identity, or none (each P chosen for the network)")
    p.add_argument("--neural", action="store_true", help="add a neural candidate and the reach(neural) step")
    p.add_argument("--name", help="network name (default from family, size and seed; with --case from -o)")
    case = p.add_argument_group("real grids (power --case)")
    case.add_argument("--case", help="a case pandapower ships (case39, case9, ...) or a MATPOWER .m / pandapower "
                      ".json file: write its classical machine model (needs -o)")
    case.add_argument("--conductances", choices=["drop", "keep"], default="drop",
                      help="the reduced network's transfer conductances: drop (the lossless model, default) or keep "
                      "(cosine terms)")
    case.add_argument("--faults", type=_bus_list, help="buses of self-clearing bolted faults, e.g. 16,21,4, or none "
                      "(default: case39 16,21,4; case9 8,6,4; other cases none); each writes <stem>_fault_bus<k>.net")
    case.add_argument("--reference", type=int, help="bus of the machine held as infinite bus (default: largest H)")
    case.add_argument("--machines", type=Path, help="CSV of machine constants, columns bus,H,xd_prime (H in s, "
                      "x'_d in pu on the system base; default: the bundled table of case39 or case9)")
    case.add_argument("--damping-rate", type=_plain_decimal, default=None,
                      help="D_i / M_i in 1/s, the same for every machine (default 0.5)")
    p.add_argument("-o", "--out", help="output .net file (default: standard output)")


def _bus_list(text: str) -> list[int]:
    """`16,21,4` -> [16, 21, 4]; `none` -> []."""
    import argparse
    if text.strip().lower() == "none":
        return []
    try:
        return [int(t) for t in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of bus numbers: {text!r}") from None


def _plain_decimal(text: str):
    import argparse
    import re
    from decimal import Decimal
    if not re.fullmatch(r"\d+(\.\d+)?", text):
        raise argparse.ArgumentTypeError(f"not a plain decimal: {text!r}")
    return Decimal(text)


def run(args) -> int:
    from cvnl_lang.generate import power_network, vdp_network

    if args.case is not None:
        return _run_case(args)
    if args.subsystems is None:
        print("cvnlc generate: --subsystems is required (or --case FILE for a real grid)", file=sys.stderr)
        return 3

    if args.name is not None and not _is_identifier(args.name):
        print(f"cvnlc generate: --name must be an identifier: {args.name!r}", file=sys.stderr)
        return 3
    try:
        if args.family == "vdp":
            text = vdp_network(args.subsystems, seed=args.seed, density=args.density, strength=args.strength,
                               neural=args.neural, name=args.name)
        else:
            text = power_network(args.subsystems, seed=args.seed, degree=args.degree, line_max=args.line_max,
                                 neural=args.neural, name=args.name, damping=args.damping, q=args.q)
    except ValueError as e:
        print(f"cvnlc generate: {e}", file=sys.stderr)
        return 3
    if args.out:
        from cvnl_lang.fsutil import atomic_write_text
        atomic_write_text(Path(args.out), text)
        print(f"wrote {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


def _run_case(args) -> int:
    from cvnl_lang.fsutil import atomic_write_text
    from cvnl_lang.generate.case_import import DEFAULT_DAMPING_RATE, case_networks

    if args.family != "power":
        print("cvnlc generate: --case imports a power grid: use `cvnlc generate power --case ...`", file=sys.stderr)
        return 3
    if not args.out:
        print("cvnlc generate: --case needs -o FILE.net (the fault-on models are written beside it)", file=sys.stderr)
        return 3
    if args.name is not None and not _is_identifier(args.name):
        print(f"cvnlc generate: --name must be an identifier: {args.name!r}", file=sys.stderr)
        return 3
    try:
        files = case_networks(args.case, Path(args.out), conductances=args.conductances, faults=args.faults,
                              reference=args.reference, machines=args.machines,
                              damping_rate=args.damping_rate or DEFAULT_DAMPING_RATE, name=args.name)
    except ValueError as e:
        print(f"cvnlc generate: {e}", file=sys.stderr)
        return 3
    for path, text in files:
        atomic_write_text(path, text)
        print(f"wrote {path}", file=sys.stderr)
    return 0


def _is_identifier(name: str) -> bool:
    import re
    return re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name) is not None
