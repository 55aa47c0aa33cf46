"""What a certified region must be before a run may claim it, and how small counts as negligible.

A region is the product of the sets {V_i <= level_i}. The run claims it only when

* every level is positive (a level 0 is the single point {0}: no region of attraction at all), and
* it contains the local step's set (Step 1's product of ellipsoids {x_i'P_i x_i <= p_i}), which is
  itself certified: a reach step that ends below it for some subsystem is a search that lost ground,
  and the local set is the better answer of the same run.

A level that passes both but whose set covers less than NEGLIGIBLE_SHARE of its subsystem's domain
is still certified; the run says so (``negligible_shares``). The measure is the report's
(report/measure.py: length, area, volume or n-volume of {x in box : V_i(x) <= level_i}), divided by
the measure of the subsystem's domain box (the product of its states' ranges).
"""
from __future__ import annotations

from fractions import Fraction

NEGLIGIBLE_SHARE = 0.01


def nonpositive(levels: dict) -> list[str]:
    """The subsystems whose level is missing or not positive."""
    return [n for n, v in levels.items() if v is None or Fraction(v) <= 0]


def below_local(levels: dict, local_levels: dict) -> list[str]:
    """For quadratic levels (the candidate of Step 1): the subsystems whose set {V_i <= level_i}
    does not contain the local set {V_i <= p_i}, i.e. level_i < p_i (same V_i, nested sets)."""
    return [n for n, p in local_levels.items() if levels.get(n) is None or Fraction(levels[n]) < Fraction(p)]


def rejection(levels: dict, local_levels: dict | None, same_candidate: bool) -> str | None:
    """Why a step's certified levels cannot be the region, or None when they can. ``same_candidate``:
    the levels are of Step 1's (quadratic) candidate, so containment of the local set is decided
    exactly by comparing levels."""
    zero = nonpositive(levels)
    if zero:
        return f"level 0 for {', '.join(zero)} (a single point, not a region)"
    if local_levels is not None and same_candidate:
        lower = below_local(levels, local_levels)
        if lower:
            return f"smaller than the local step's set for {', '.join(lower)}"
    return None


def negligible_shares(ctx, region: dict) -> dict[str, float]:
    """{subsystem: share of its domain's measure} for each subsystem of ``region`` ({name:
    {"candidate", "level"}}) whose certified set covers less than NEGLIGIBLE_SHARE of its domain."""
    from cvnl_lang.report.area import box_volume
    from cvnl_lang.report.measure import measure_table
    out = {}
    for n, r in region.items():
        measure = measure_table(ctx, r["candidate"], {n: r["level"]})[n].value
        share = measure / box_volume(ctx.ir.subsystem(n))
        if share < NEGLIGIBLE_SHARE:
            out[n] = share
    return out


def negligible_text(shares: dict[str, float]) -> str:
    """'A 0.31%, C 0.0012%': for the result line and the report."""
    return ", ".join(f"{n} {100 * s:.2g}%" for n, s in shares.items())


def network_negligible(ir, network) -> dict[str, float]:
    """The network form's subsystems whose slice {x_i : V(x_i, 0) <= c} (every other subsystem at its
    origin) covers less than NEGLIGIBLE_SHARE of its domain box (grid estimates, report/network_sets.py)."""
    from cvnl_lang.report.area import box_volume
    from cvnl_lang.report.network_sets import NetworkSet
    from cvnl_lang.verify.outputs.network_json import network_json
    states = {s.name: [st.name for st in s.states] for s in ir.subsystems}
    ns = NetworkSet(network_json(network), states)
    out = {}
    for s in ir.subsystems:
        share = ns.slice_measure(s.name) / box_volume(s)
        if share < NEGLIGIBLE_SHARE:
            out[s.name] = share
    return out
