"""`cvnlc generate vdp|power --subsystems N --seed S -o FILE.net`: write a large generated model."""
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
    p.add_argument("--subsystems", "-n", type=int_in(1), required=True, help="number of subsystems")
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
    p.add_argument("--name", help="network name (default from family, size and seed)")
    p.add_argument("-o", "--out", help="output .net file (default: standard output)")


def run(args) -> int:
    from cvnl_lang.generate import power_network, vdp_network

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


def _is_identifier(name: str) -> bool:
    import re
    return re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name) is not None
