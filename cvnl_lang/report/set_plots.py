"""One figure of certified sets per subsystem, by its dimension: 1-D sets as intervals (a bar per
set over the domain), 2-D sets as level curves (the paper's Fig. 3), 3-D and higher as level
curves on coordinate-plane slices through the origin."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cvnl_lang.report.area import grid_values, values_at

COLORS = {"quadratic": "tab:blue", "neural": "tab:red", "polynomial": "tab:green"}
PLOT_GRID = (301, 661)
LINE_POINTS = 20_001
SLICE_POINTS = 201


@dataclass(frozen=True)
class CertifiedSet:
    kind: str       # the candidate
    role: str       # "isolated" | "interconnected"
    level: float
    color: str
    linestyle: str

    @property
    def label(self) -> str:
        return f"{self.kind}, {self.role}"


def certified_sets(outcome, candidates, name: str, final_kind_levels: dict) -> list[CertifiedSet]:
    """Every candidate's isolated set, then its interconnected one where a step certified it: a
    reach chain's, or the region itself where no reach step of its kind did (Step 1's set)."""
    out = []
    region = (getattr(outcome, "region", None) or {}).get(name) or {}
    for kind, per in outcome.isolated.items():
        if kind not in candidates or not per[name].ok:
            continue
        col = COLORS.get(kind, "k")
        out.append(CertifiedSet(kind, "isolated", float(per[name].outer), col, "--"))
        if kind in final_kind_levels:
            out.append(CertifiedSet(kind, "interconnected", float(final_kind_levels[kind][name]), col, "-"))
        elif region.get("candidate") == kind and region.get("level") is not None:
            out.append(CertifiedSet(kind, f"interconnected ({region.get('step') or 'region'})",
                                    float(region["level"]), col, "-"))
    return out


def missing_set_note(outcome, sets: list[CertifiedSet]) -> str | None:
    """The figure's note when it shows no interconnected set, with why."""
    if any(s.role.startswith("interconnected") for s in sets):
        return None
    why = getattr(outcome, "reason", None) or f"result {getattr(outcome, 'result', 'unknown')}"
    return f"no interconnected set certified: {why}"


def sets_figure(plt, network: str, sub, sets: list[CertifiedSet], candidates, truth: dict | None = None,
                note: str | None = None):
    """truth: for 2-D subsystems, the simulation estimates of report/truth.py ({"isolated": (axes,
    points, mask), "limit": (axes, mask) or None}), drawn as dotted boundaries. note: a line under
    the figure (what it leaves out, and why)."""
    n = len(sub.states)
    if n == 1:
        fig = _interval_figure(plt, network, sub, sets, candidates)
    elif n == 2:
        fig = _plane_figure(plt, network, sub, sets, candidates, truth)
    else:
        fig = _slices_figure(plt, network, sub, sets, candidates)
    if note:
        fig.text(0.5, 0.005, note, ha="center", va="bottom", fontsize=6.5, wrap=True, color="0.3")
    return fig


def _contour(ax, x, y, Z, s: CertifiedSet) -> str:
    """The level curve of s, and its legend label. A level outside the values drawn has no curve
    (matplotlib would warn): the label then says the set covers the whole plot, or misses it."""
    lo, hi = float(np.min(Z)), float(np.max(Z))
    if lo < s.level < hi:
        ax.contour(x, y, Z, levels=[s.level], colors=[s.color],
                   linestyles="--" if s.linestyle == "--" else None)
        return s.label
    return s.label + (" (covers the whole plot)" if s.level >= hi else " (not in this plot)")


def _legend(ax, **kwargs) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kwargs)


# the simulation estimates (report/truth.py): never certified, drawn dotted
TRUTH_STYLES = {"isolated": ("0.25", "true isolated ROA, estimated (simulation)"),
                "limit": ("tab:purple", "compositional limit, estimated (simulation)")}


def _truth_contours(ax, truth: dict) -> None:
    for key, (color, label) in TRUTH_STYLES.items():
        got = truth.get(key)
        if got is None:
            continue
        axes, mask = (got[0], got[2]) if key == "isolated" else got
        Z = mask.reshape(len(axes[0]), len(axes[1])).T.astype(float)
        if Z.min() < 0.5 < Z.max():
            ax.contour(axes[0], axes[1], Z, levels=[0.5], colors=[color], linestyles=":", linewidths=1.4)
        else:
            label += " (covers the whole plot)" if Z.min() >= 0.5 else " (empty)"
        ax.plot([], [], color=color, ls=":", lw=1.4, label=label)


def _plane_figure(plt, network, sub, sets, candidates, truth=None):
    n = sub.name
    fig, ax = plt.subplots(figsize=(4.2, 5.6))
    for s in sets:
        V, _vol, axes = grid_values(candidates[s.kind][n], sub, PLOT_GRID)
        Z = V.reshape(len(axes[0]), len(axes[1])).T
        label = _contour(ax, axes[0], axes[1], Z, s)
        ax.plot([], [], color=s.color, ls=s.linestyle, label=label)
    if truth:
        _truth_contours(ax, truth)
    ax.set_xlim(float(sub.states[0].lo), float(sub.states[0].hi))
    ax.set_ylim(float(sub.states[1].lo), float(sub.states[1].hi))
    ax.set_xlabel(f"{n}.{sub.states[0].name}")
    ax.set_ylabel(f"{n}.{sub.states[1].name}")
    ax.set_title(f"{network}: {n}")
    _legend(ax, fontsize=7, loc="lower right")
    fig.tight_layout()
    return fig


def _runs(x: np.ndarray, inside: np.ndarray) -> list[tuple[float, float]]:
    """The maximal intervals [start, end] of grid points where inside holds."""
    edges = np.diff(np.concatenate([[0], inside.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(x[a]), float(x[b])) for a, b in zip(starts, ends)]


def _interval_figure(plt, network, sub, sets, candidates):
    n, st = sub.name, sub.states[0]
    lo, hi = float(st.lo), float(st.hi)
    x = np.linspace(lo, hi, LINE_POINTS)
    values = {}
    fig, ax = plt.subplots(figsize=(6.0, 1.4 + 0.45 * max(1, len(sets))))
    rows = list(reversed(sets))  # the first set on top
    for y, s in enumerate(rows):
        if s.kind not in values:
            values[s.kind] = values_at(candidates[s.kind][n], x[:, None])
        ax.broken_barh([(lo, hi - lo)], (y - 0.35, 0.7), facecolors="0.92", edgecolors="0.6")
        spans = [(a, b - a) for a, b in _runs(x, values[s.kind] <= s.level)]
        if spans:
            ax.broken_barh(spans, (y - 0.25, 0.5), facecolors=s.color, alpha=0.45 if s.role == "isolated" else 0.9,
                           hatch="//" if s.role == "isolated" else None, edgecolors=s.color)
    labels = [s.label + ("" if _runs(x, values[s.kind] <= s.level) else " (too small to draw)") for s in rows]
    ax.set_yticks(range(len(rows)), labels, fontsize=7)
    ax.set_ylim(-0.6, max(1, len(rows)) - 0.4)
    pad = 0.03 * (hi - lo)
    ax.set_xlim(lo - pad, hi + pad)
    ax.set_xlabel(f"{n}.{st.name} (grey: the domain [{st.lo}, {st.hi}])")
    ax.set_title(f"{network}: {n} (1-D: certified intervals)")
    fig.tight_layout()
    return fig


def _planes(n: int) -> list[tuple[int, int]]:
    return [(0, 1), (0, 2), (1, 2)] if n == 3 else [(0, 1), (0, 2)]


def _slice_points(sub, i: int, j: int):
    """The SLICE_POINTS^2 points of the (i, j) coordinate plane through the origin (the other
    coordinates at 0, or the nearest domain bound when 0 is outside the domain)."""
    anchor = np.array([min(max(0.0, float(st.lo)), float(st.hi)) for st in sub.states])
    xi = np.linspace(float(sub.states[i].lo), float(sub.states[i].hi), SLICE_POINTS)
    xj = np.linspace(float(sub.states[j].lo), float(sub.states[j].hi), SLICE_POINTS)
    A, B = np.meshgrid(xi, xj, indexing="ij")
    X = np.tile(anchor, (A.size, 1))
    X[:, i], X[:, j] = A.ravel(), B.ravel()
    fixed = [f"{st.name} = {anchor[k]:g}" for k, st in enumerate(sub.states) if k not in (i, j)]
    return xi, xj, X, fixed


def _slices_figure(plt, network, sub, sets, candidates):
    n, dim = sub.name, len(sub.states)
    planes = _planes(dim)
    fig, axes = plt.subplots(1, len(planes), figsize=(4.0 * len(planes), 4.6), layout="constrained")
    for k, (ax, (i, j)) in enumerate(zip(axes, planes)):
        xi, xj, X, fixed = _slice_points(sub, i, j)
        values = {}
        for s in sets:
            if s.kind not in values:
                values[s.kind] = values_at(candidates[s.kind][n], X).reshape(len(xi), len(xj)).T
            label = _contour(ax, xi, xj, values[s.kind], s)
            if k == 0:
                ax.plot([], [], color=s.color, ls=s.linestyle, label=label)
        ax.set_xlim(xi[0], xi[-1])
        ax.set_ylim(xj[0], xj[-1])
        ax.set_xlabel(f"{n}.{sub.states[i].name}")
        ax.set_ylabel(f"{n}.{sub.states[j].name}")
        ax.set_title("slice " + ", ".join(fixed), fontsize=8)
    _legend(axes[0], fontsize=7, loc="lower right")
    which = "the three coordinate planes" if dim == 3 else "the first two coordinate planes"
    fig.suptitle(f"{network}: {n} ({dim}-D: slices through the origin on {which})", fontsize=9)
    return fig


# ---------------------------------------------------------------- the network form (report/network_sets.py)
SLICE_STYLE = ("k", "slice of R: V(x_i, 0) = c, the other subsystems at their origin")
DRAW_COLOR = "tab:orange"
BOX_COLOR = "0.45"


def network_sets_figure(plt, network: str, sub, ns, draws: np.ndarray, sets: list[CertifiedSet], candidates,
                        truth: dict | None = None):
    """Subsystem ``sub``'s view of the network set R = {x in D : V(x) <= c}: the slice's boundary
    (V(x_i, 0) = c on D_i), the projection of ``draws`` (points of R) onto its states, the box D_i,
    and beside them the isolated sets of ``sets``. 1-D: the slice as intervals; 3-D and more: the
    first coordinate planes, as for product sets."""
    dim = len(sub.states)
    projected = ns.project(draws, sub.name) if draws.shape[0] else np.zeros((0, dim))
    if dim == 1:
        fig = _network_interval_figure(plt, network, sub, ns, projected)
    else:
        planes = [(0, 1)] if dim == 2 else _planes(dim)
        fig, axes = plt.subplots(1, len(planes), figsize=(4.4 * len(planes), 5.9), squeeze=False,
                                 layout="constrained")
        fig.get_layout_engine().set(rect=(0, 0.06, 1, 0.94))  # room for the note under the axes
        for k, (ax, (i, j)) in enumerate(zip(axes[0], planes)):
            _network_plane(ax, sub, ns, projected, sets, candidates, i, j, legend=k == 0)
            if dim == 2 and truth:
                _truth_contours(ax, truth)
        _legend(axes[0][0], fontsize=6.5, loc="lower right", markerscale=6)
        which = "" if dim == 2 else f" ({dim}-D: coordinate planes through the origin)"
        fig.suptitle(f"{network}: {sub.name}, network form{which}", fontsize=9)
    fig.text(0.5, 0.005, "R is one set in the whole network's space: the curve is its slice with every other "
             f"subsystem at its origin; the points are {draws.shape[0]} draws from R seen in {sub.name}'s states "
             "(they may lie outside the slice)", ha="center", va="bottom", fontsize=6, wrap=True, color="0.3")
    return fig


def _network_plane(ax, sub, ns, projected, sets, candidates, i: int, j: int, legend: bool) -> None:
    """One coordinate plane (i, j) of subsystem ``sub``: the slice of R through the origin (its other
    states at 0, clipped to D_i so that the curve closes along the box), the draws' projection, the
    box, the isolated sets."""
    n, box = sub.name, ns.box[sub.name]
    xi = np.linspace(float(sub.states[i].lo), float(sub.states[i].hi), SLICE_POINTS)
    xj = np.linspace(float(sub.states[j].lo), float(sub.states[j].hi), SLICE_POINTS)
    A, B = np.meshgrid(xi, xj, indexing="ij")
    P = np.zeros((A.size, len(sub.states)))
    P[:, i], P[:, j] = A.ravel(), B.ravel()
    V = ns.slice_values(n, P)
    in_box = np.all((P >= box[:, 0]) & (P <= box[:, 1]), axis=1)
    above = max(2.0 * ns.level, float(np.max(V)) + 1.0)
    Z = np.where(in_box, V, above).reshape(len(xi), len(xj)).T
    color, label = SLICE_STYLE
    if float(np.min(Z)) < ns.level < float(np.max(Z)):
        ax.contour(xi, xj, Z, levels=[ns.level], colors=[color], linewidths=1.6)
    else:
        label += " (covers the whole plot)" if ns.level >= float(np.max(Z)) else " (not in this plot)"
    if legend:
        ax.plot([], [], color=color, lw=1.6, label=label)
    if projected.shape[0]:
        ax.scatter(projected[:, i], projected[:, j], s=1.5, color=DRAW_COLOR, alpha=0.35, linewidths=0,
                   label=f"draws from R, projected ({projected.shape[0]})" if legend else None, rasterized=True)
    (lo_i, hi_i), (lo_j, hi_j) = box[i], box[j]
    ax.plot([lo_i, hi_i, hi_i, lo_i, lo_i], [lo_j, lo_j, hi_j, hi_j, lo_j], color=BOX_COLOR, ls="-.", lw=1,
            label=f"box D_{n}" if legend else None)
    if len(sub.states) == 2:  # the isolated certificates beside R, as on the product form's plots
        for s in sets:
            Vs, _vol, axes = grid_values(candidates[s.kind][n], sub, PLOT_GRID)
            lab = _contour(ax, axes[0], axes[1], Vs.reshape(len(axes[0]), len(axes[1])).T, s)
            if legend:
                ax.plot([], [], color=s.color, ls=s.linestyle, label=lab)
    # a margin beyond the domain, so that a box D_i equal to the domain shows as a frame
    pad_i, pad_j = 0.03 * (xi[-1] - xi[0]), 0.03 * (xj[-1] - xj[0])
    ax.set_xlim(xi[0] - pad_i, xi[-1] + pad_i)
    ax.set_ylim(xj[0] - pad_j, xj[-1] + pad_j)
    ax.set_xlabel(f"{n}.{sub.states[i].name}")
    ax.set_ylabel(f"{n}.{sub.states[j].name}")


def _network_interval_figure(plt, network, sub, ns, projected):
    n, st = sub.name, sub.states[0]
    lo, hi = float(st.lo), float(st.hi)
    x = np.linspace(lo, hi, LINE_POINTS)
    V = ns.slice_values(n, x[:, None])
    inside = (V <= ns.level) & (x >= ns.box[n][0, 0]) & (x <= ns.box[n][0, 1])
    fig, ax = plt.subplots(figsize=(6.0, 2.2))
    ax.broken_barh([(lo, hi - lo)], (0.65, 0.7), facecolors="0.92", edgecolors="0.6")
    spans = [(a, b - a) for a, b in _runs(x, inside)]
    if spans:
        ax.broken_barh(spans, (0.75, 0.5), facecolors=SLICE_STYLE[0], alpha=0.8)
    if projected.shape[0]:
        ax.scatter(projected[:, 0], np.random.default_rng(0).uniform(-0.3, 0.3, projected.shape[0]), s=1.5,
                   color=DRAW_COLOR, alpha=0.35, linewidths=0, rasterized=True)
    ax.set_yticks([0, 1], [f"draws from R, projected ({projected.shape[0]})",
                           "slice of R (others at origin)" + ("" if spans else ": too small to draw")], fontsize=7)
    ax.set_ylim(-0.6, 1.6)
    pad = 0.03 * (hi - lo)
    ax.set_xlim(lo - pad, hi + pad)
    ax.set_xlabel(f"{n}.{st.name} (grey: the domain [{st.lo}, {st.hi}])")
    ax.set_title(f"{network}: {n}, network form (1-D)")
    fig.tight_layout()
    return fig
