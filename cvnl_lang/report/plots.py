"""Plots: per subsystem the certified sets (isolated and interconnected) of every candidate, as in
the paper's Fig. 3 (report/set_plots.py draws each dimension), and the convergence of the reach
iterations."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from cvnl_lang.report.set_plots import certified_sets, missing_set_note, network_sets_figure, sets_figure

# draws from the network form's set R whose projections the plots show (report/network_sets.py)
NETWORK_PLOT_DRAWS = 3000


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


def chains_to_plot(outcome) -> list:
    """The reach steps whose chain the convergence plot draws: the best certified one of each kind."""
    return [st for st in outcome.steps
            if st.ok and st.detail and st.detail.get("chain") is not None and st.detail.get("kind_best")]


def plot_notes(outcome, network: bool = False) -> list[str]:
    """What the plots leave out, and why (the report lists these beside the plots). network: the
    run certified the network form, whose plots show R's slices and projections."""
    notes = []
    if network:
        notes.append("sets_<subsystem>: the network set R seen in each subsystem's states: its slice "
                     "{x_i in D_i : V(x_i, 0) <= c} (every other subsystem at its origin) as a curve, "
                     f"{NETWORK_PLOT_DRAWS} draws from R projected onto the subsystem as points, the box D_i "
                     "and the isolated sets")
    if not chains_to_plot(outcome):
        notes.append("no convergence plot: no reach step certified a chain"
                     + ("" if getattr(outcome, "result", None) in ("certified", None) else f" (result {outcome.result})"))
    return notes


def plot_all(ctx, outcome, out_dir: Path, truth_masks: dict | None = None, network_set=None) -> list[Path]:
    """truth_masks: the report's simulation estimates per subsystem (``build_report``'s
    ``_truth_masks``), drawn as boundaries on the 2-D plots. network_set: the network form's set R
    (report/network_sets.py), or None. A run with no certified reach chain gets no convergence plot
    (an empty one said nothing); one left by an earlier run is removed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plot_dir = Path(out_dir) / "plots"
    plot_dir.mkdir(parents=True, exist_ok=True)
    written = []
    final_kind_levels: dict = {}
    for st in chains_to_plot(outcome):
        kind = "quadratic" if "quadratic" in st.name else st.name[6:].split(")")[0]
        final_kind_levels[kind] = st.levels
    truth = truth_masks or {}
    draws = None
    if network_set is not None:
        draws = network_set.draws(NETWORK_PLOT_DRAWS, np.random.default_rng(0), inside=True)
    for sub in ctx.ir.subsystems:
        sets = certified_sets(outcome, ctx.candidates, sub.name, final_kind_levels)
        if network_set is not None:
            fig = network_sets_figure(plt, ctx.ir.network, sub, network_set, draws, sets, ctx.candidates,
                                      truth.get(sub.name))
        else:
            fig = sets_figure(plt, ctx.ir.network, sub, sets, ctx.candidates, truth.get(sub.name),
                              note=missing_set_note(outcome, sets))
        written += _save(fig, plot_dir / f"sets_{sub.name}")
        plt.close(fig)
    chains = chains_to_plot(outcome)
    if not chains:
        for ext in ("png", "pdf"):
            (plot_dir / f"convergence.{ext}").unlink(missing_ok=True)
        return written
    fig, ax = plt.subplots(figsize=(6, 4))
    for st in chains:
        ch = st.detail["chain"]
        starts = {n: float(v) for n, v in ch.levels[0].items() if float(v) > 0}  # a ratio needs a start
        named = len(starts) <= 4
        for k, n in enumerate(starts):
            seq = np.array([float(lv[n]) for lv in ch.levels]) / starts[n]
            # one legend entry per subsystem when there are few, else one per step (its first line)
            label = f"{st.name} {n}" if named else (f"{st.name} ({len(starts)} subsystems)" if k == 0 else None)
            ax.plot(range(len(seq)), seq, marker=".", lw=1, label=label)
    ax.set_xlabel("reach iteration m")
    ax.set_ylabel("level / start level")
    ax.set_yscale("log")
    ax.set_title("reach iterations (Jacobi): inner levels per subsystem")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    written += _save(fig, plot_dir / "convergence")
    plt.close(fig)
    return written
