"""Outward-rounding primitives for float64 torch tensors.

Every float64 operation (+, -, *, /) is correctly rounded to nearest, so its exact result lies
within half an ulp of the computed one: one ``nextafter`` step outward gives a rigorous bound
(also for subnormals and overflow to +-inf). Library functions (tanh, exp, log, sin, ...) are not
correctly rounded; we assume an error below 32 ulp (their documented accuracy is <= 1-4 ulp) and
pad by a relative 2**-47 plus an absolute 2**-1000 before the outward step. Sums of m
non-negative terms (radii, error magnitudes) are inflated by (1 + 2(m+2)u), which dominates
Higham's gamma_m = m u / (1 - m u), and then stepped up once.

All of this assumes IEEE gradual underflow (torch's default: no flush-to-zero), as the one-step
bounds do for subnormal results.
"""
from __future__ import annotations

import torch

F64 = torch.float64
U = 2.0 ** -53            # unit roundoff
LIB_REL = 2.0 ** -47       # library function padding (32 ulp relative)
TINY = 2.0 ** -1000        # absolute padding covering underflow
INF = float("inf")
_NEG_INF = torch.tensor(-INF, dtype=F64)
_POS_INF = torch.tensor(INF, dtype=F64)


def dn(x: torch.Tensor) -> torch.Tensor:
    return torch.nextafter(x, _NEG_INF)


def up(x: torch.Tensor) -> torch.Tensor:
    return torch.nextafter(x, _POS_INF)


def up_sum(x: torch.Tensor, m: int) -> torch.Tensor:
    """A rigorous upper bound of an exact sum of m >= 1 non-negative terms computed as ``x``."""
    return up(x * (1.0 + 2.0 * (m + 2) * U) + TINY)


def lib_dn(x: torch.Tensor) -> torch.Tensor:
    return dn(x - (x.abs() * LIB_REL + TINY))


def lib_up(x: torch.Tensor) -> torch.Tensor:
    return up(x + (x.abs() * LIB_REL + TINY))


def sanitize(lo: torch.Tensor, hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """An enclosure that is not a real interval becomes the whole line, so that it never proves
    anything: NaN bounds (inf - inf, 0 * inf, domain errors), inverted ones (lo > hi, which would
    pass every "hi <= bound" test) and ends at the wrong infinity ([inf, inf], [-inf, -inf])."""
    # fast path, one reduction: hi - lo >= 0 holds exactly when lo <= hi and the ends are not both
    # the same infinity (that difference is NaN) -- and NaN compares false; a negative difference
    # of floats is never rounded to zero (gradual underflow)
    if lo.numel() and bool((hi - lo).min() >= 0):
        return lo, hi
    bad = ~((lo <= hi) & (lo < INF) & (hi > -INF))    # NaN compares false
    if bool(bad.any()):
        lo = torch.where(bad, -INF, lo)
        hi = torch.where(bad, INF, hi)
    return lo, hi


def mid_rad(lo: torch.Tensor, hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A float midpoint m and radius r with [lo, hi] inside [m - r, m + r] (r rounded up)."""
    m = lo * 0.5 + hi * 0.5
    # m is finite iff lo and hi are (no overflow: halves are added); otherwise centre 0 and
    # radius inf (hi - 0 or 0 - lo is infinite); NaN inputs give a NaN radius, never a proof.
    # (A finite sum of all of them means every one is finite: the mask only when it is not.)
    if not bool(torch.isfinite(m.sum())):
        m = torch.where(torch.isfinite(m), m, 0.0)
    # up(max(up(a), up(b))) == up(up(max(a, b))): nextafter is monotone (NaN stays NaN)
    r = up(up(torch.maximum(hi - m, m - lo)))
    return m, r
