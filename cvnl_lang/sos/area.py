"""Area of a certified sublevel set {V <= level} inside a 2-D box, on a uniform grid.

This is the scale-free comparison measure of the reference table (1001 x 2201 grid points on
[-2.5,2.5]x[-5.5,5.5]); it is a measurement, not part of any proof."""
from __future__ import annotations

import numpy as np

from cvnl_lang.sos import numpoly as npl


def sublevel_area(v: dict, level: float, box, grid=(1001, 2201), chunk: int = 200_000) -> float:
    """(fraction of grid points with V <= level) x box area; ``v`` is a NumPoly."""
    (lo1, hi1), (lo2, hi2) = [(float(a), float(b)) for a, b in box]
    g1 = np.linspace(lo1, hi1, grid[0])
    g2 = np.linspace(lo2, hi2, grid[1])
    a, b = np.meshgrid(g1, g2, indexing="ij")
    points = np.column_stack([a.ravel(), b.ravel()])
    inside = 0
    for start in range(0, len(points), chunk):
        inside += int(np.count_nonzero(npl.evaluate(v, points[start:start + chunk]) <= level))
    return inside / len(points) * (hi1 - lo1) * (hi2 - lo2)
