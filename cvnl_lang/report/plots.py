"""Plots: per subsystem the certified sets (isolated and interconnected) of every candidate, as in
the paper's Fig. 3, and the convergence of the reach iterations."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from cvnl_lang.report.area import _grid_values

COLORS = {"quadratic": "tab:blue", "neural": "tab:red", "polynomial": "tab:green"}
PLOT_GRID = (301, 661)


def _save(fig, path: Path) -> list[Path]:
    out = []
    for ext in ("png", "pdf"):
        final = path.with_suffix("." + ext)
        fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix="." + ext, dir=final.parent)
        os.close(fd)
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, final)
        out.append(final)
    return out


def plot_all(ctx, outcome, out_dir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plot_dir = Path(out_dir) / "plots"
    plot_dir.mkdir(parents=True, exist_ok=True)
    written = []
    final_kind_levels: dict = {}
    for st in outcome.steps:
        if st.ok and st.levels and st.detail.get("kind_best"):
            kind = "quadratic" if "quadratic" in st.name else st.name[6:].split(")")[0]
            final_kind_levels[kind] = st.levels
    for sub in ctx.ir.subsystems:
        if len(sub.states) != 2:
            continue
        n = sub.name
        fig, ax = plt.subplots(figsize=(4.2, 5.6))
        for kind, per in outcome.isolated.items():
            if kind not in ctx.candidates or not per[n].ok:
                continue
            V, _vol, axes = _grid_values(ctx.candidates[kind][n], sub, PLOT_GRID)
            Z = V.reshape(len(axes[0]), len(axes[1])).T
            col = COLORS.get(kind, "k")
            ax.contour(axes[0], axes[1], Z, levels=[float(per[n].outer)], colors=[col], linestyles="--")
            ax.plot([], [], color=col, ls="--", label=f"{kind}, isolated")
            if kind in final_kind_levels:
                ax.contour(axes[0], axes[1], Z, levels=[float(final_kind_levels[kind][n])], colors=[col])
                ax.plot([], [], color=col, label=f"{kind}, interconnected")
        ax.set_xlim(float(sub.states[0].lo), float(sub.states[0].hi))
        ax.set_ylim(float(sub.states[1].lo), float(sub.states[1].hi))
        ax.set_xlabel(f"{n}.{sub.states[0].name}")
        ax.set_ylabel(f"{n}.{sub.states[1].name}")
        ax.set_title(f"{ctx.ir.network}: {n}")
        ax.legend(fontsize=7, loc="lower right")
        fig.tight_layout()
        written += _save(fig, plot_dir / f"sets_{n}")
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for st in outcome.steps:
        ch = st.detail.get("chain") if st.detail else None
        if ch is None or not st.ok or not st.detail.get("kind_best"):
            continue
        for n in ch.levels[0]:
            seq = np.array([float(lv[n]) for lv in ch.levels]) / float(ch.levels[0][n])
            ax.plot(range(len(seq)), seq, marker=".", lw=1, label=f"{st.name} {n}" if len(ch.levels[0]) <= 4 else None)
        ax.plot([], [], label=st.name)
    ax.set_xlabel("reach iteration m")
    ax.set_ylabel("level / start level")
    ax.set_yscale("log")
    ax.set_title("reach iterations (Jacobi): inner levels per subsystem")
    ax.legend(fontsize=7)
    fig.tight_layout()
    written += _save(fig, plot_dir / "convergence")
    plt.close(fig)
    return written
