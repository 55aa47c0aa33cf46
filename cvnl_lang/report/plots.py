"""Plots: per subsystem the certified sets (isolated and interconnected) of every candidate, as in
the paper's Fig. 3 (report/set_plots.py draws each dimension), and the convergence of the reach
iterations."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from cvnl_lang.report.set_plots import certified_sets, sets_figure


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


def plot_all(ctx, outcome, out_dir: Path, truth_masks: dict | None = None) -> list[Path]:
    """truth_masks: the report's simulation estimates per subsystem (``build_report``'s
    ``_truth_masks``), drawn as boundaries on the 2-D plots."""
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
    truth = truth_masks or {}
    for sub in ctx.ir.subsystems:
        sets = certified_sets(outcome, ctx.candidates, sub.name, final_kind_levels)
        fig = sets_figure(plt, ctx.ir.network, sub, sets, ctx.candidates, truth.get(sub.name))
        written += _save(fig, plot_dir / f"sets_{sub.name}")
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
    if ax.get_legend_handles_labels()[0]:  # no certified reach step: nothing to name
        ax.legend(fontsize=7)
    fig.tight_layout()
    written += _save(fig, plot_dir / "convergence")
    plt.close(fig)
    return written
