"""What certificate.json states of a refutation, so that `cvnlc recheck` can re-derive it.

The record holds exact numbers only where the argument rests on them:

* the linearisation A = Df(0) of the whole network (every subsystem's equations plus its incoming
  couplings, differentiated at the origin), in the model's state order, as exact rationals "p/q";
* a box [re_lo, re_hi] x [im_lo, im_hi] with exact rational corners that holds an eigenvalue of A
  and lies in Re > 0 (re_lo > 0).

The box is the proved enclosure widened a little (``RELATIVE_SLACK``) and rounded outward to short
dyadic rationals: a checker that proves the eigenvalue by another method, with its own rounding,
gets an enclosure of its own that still fits inside. It never widens across Re = 0.
"""
from __future__ import annotations

from fractions import Fraction

CLAIM = ("the origin is unstable: A = Df(0) of the network has an eigenvalue with positive real part "
         "(Lyapunov's indirect method; the vector field is smooth near the origin)")
LINEARISATION_METHOD = ("exact Jacobian at the origin of the network's vector field: each subsystem's "
                        "equations plus the couplings into it, in rationals")
# the stated box's half-width, relative to max(1, |λ|)
RELATIVE_SLACK = Fraction(1, 2 ** 20)


def arb_interval(ball) -> tuple[Fraction, Fraction]:
    """The exact interval [mid - rad, mid + rad] of an arb ball."""
    man, exp = ball.mid().man_exp()
    mid = _dyadic(int(man), int(exp))
    rman, rexp = ball.rad().man_exp()
    rad = _dyadic(int(rman), int(rexp))
    return mid - rad, mid + rad


def _dyadic(man: int, exp: int) -> Fraction:
    return Fraction(man) * (Fraction(2) ** exp)


def stated_box(real: tuple[Fraction, Fraction], imag: tuple[Fraction, Fraction]):
    """The box the certificate states around the proved enclosure ``real`` x ``imag`` (re lo > 0)."""
    scale = max(Fraction(1), abs(real[0]), abs(real[1]), abs(imag[0]), abs(imag[1]))
    slack = RELATIVE_SLACK * scale
    grid = Fraction(1, 2 ** _grid_bits(slack))
    re_lo = _down(real[0] - slack, grid)
    if re_lo <= 0:          # never across Re = 0: halfway to the proved lower end instead
        re_lo = real[0] / 2
    return ((re_lo, _up(real[1] + slack, grid)),
            (_down(imag[0] - slack, grid), _up(imag[1] + slack, grid)))


def _grid_bits(slack: Fraction) -> int:
    """The finest power of two that is at most a quarter of the slack: corners stay short."""
    bits = 0
    while Fraction(1, 2 ** bits) > slack / 4:
        bits += 1
    return bits


def _down(x: Fraction, grid: Fraction) -> Fraction:
    return (x / grid).__floor__() * grid


def _up(x: Fraction, grid: Fraction) -> Fraction:
    return (x / grid).__ceil__() * grid


def refutation_record(states: list[str], entries: dict[tuple[int, int], Fraction], enclosure,
                      approx: complex) -> dict:
    """The JSON-ready record of a proved refutation (``enclosure``: enclose.EigenvalueEnclosure)."""
    real, imag = stated_box(arb_interval(enclosure.real), arb_interval(enclosure.imag))
    return {
        "claim": CLAIM,
        "linearisation": {"method": LINEARISATION_METHOD, "states": list(states),
                          "entries": [[i, j, str(v)] for (i, j), v in sorted(entries.items()) if v != 0]},
        "eigenvalue": {"real": [str(real[0]), str(real[1])], "imag": [str(imag[0]), str(imag[1])],
                       "approx": [approx.real, approx.imag], "method": enclosure.method},
    }
