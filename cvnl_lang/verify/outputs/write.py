"""Everything a finished verification writes under OUT, in one place:

certificate.json (with the certified areas, or the network form's set), report.md/json, plots/,
ir.json, bounds.json and weights/<S>.npz (what `cvnlc emit-smt` and `cvnlc recheck` re-read), and
smt/: one SMT-LIB file per decided answer and dialect with smt/manifest.json (``smt_files.py``).
Every file is written atomically; the run itself (``verify.run.job``) writes nothing.
"""
from __future__ import annotations

import io
import json
from pathlib import Path

from cvnl_lang.fsutil import atomic_write_bytes, atomic_write_text

# trajectories the report simulates from inside and from just outside the certified set (an
# estimate beside the certificate, as `cvnlc simulate` gives; about 10 s for vdp10, whatever the count:
# the time is in the 4000 integration steps)
SIMULATED_TRAJECTORIES = 200


def write_run(run, out_dir: Path, *, plots: bool = True, estimates: bool = True, say=print,
              run_files: bool = True) -> dict:
    """Write the outputs of ``run`` (a ``verify.run.job.VerifyRun``); returns the report.
    ``run_files=False``: ir.json, bounds.json, weights/ and smt/ in ``out_dir`` are already this
    run's (the last thing written there was this run's outputs) and are not written again."""
    from cvnl_lang.report.area import area_table
    from cvnl_lang.report.tables import build_report, write_report
    from cvnl_lang.verify.outputs.certificate import build_certificate, certificate_entries, write_certificate

    out_dir = Path(out_dir)
    ir, cands, outcome, ctx = run.ir, run.candidates, run.outcome, run.context
    areas = {}
    for n, r in outcome.region.items():
        areas.update(area_table(ctx, r["candidate"], {n: r["level"]}))
    cert = build_certificate(ir, cands, outcome, areas=areas)
    if outcome.linearisation is not None:
        cert["linearisation"] = outcome.linearisation  # the eigenvalue a refutation rests on, or the hint
    write_certificate(out_dir, cert)
    simulation = None
    if estimates and outcome.result == "certified":
        simulation = _simulate(cert, SIMULATED_TRAJECTORIES)
    # the network form's set R, read back from the certificate just built: the report and the plots
    # show the set that `cvnlc simulate` and the checker read
    network = None
    if cert.get("form") == "network":
        from cvnl_lang.report.network_sets import network_set
        network = network_set(cert)
    # a refuted network has no region to compare with the truth: its estimates would only cost time
    report = build_report(ctx, outcome, estimates=estimates and outcome.result != "refuted", simulation=simulation,
                          network_set=network)
    if getattr(outcome, "faults", None):   # certified CCT bounds beside simulated CCTs (an estimate)
        from cvnl_lang.report.cct import fault_rows
        report["faults"] = fault_rows(ir, outcome)
    write_report(out_dir, report)
    if plots:
        from cvnl_lang.report.plots import plot_all
        plot_all(ctx, outcome, out_dir, truth_masks=report["_truth_masks"], network_set=network)
    if run_files:
        _write_run_files(ir, cands, outcome, out_dir)
        _write_smt(certificate_entries(outcome), out_dir, say)
    return report


def _simulate(certificate: dict, samples: int) -> dict:
    """Trajectories of the whole network from the certified set and from just outside it, rebuilt
    from the certificate alone (``verify.simulate``, as `cvnlc simulate`): an estimate for the
    report; a failure is a note there."""
    import time

    from cvnl_lang.verify.simulate import OUTSIDE_FACTOR, simulate_certificate
    t0 = time.perf_counter()
    try:
        sim = simulate_certificate(certificate, n_inside=samples, n_outside=samples)
    except Exception as e:  # noqa: BLE001 - estimates never stop a report
        return {"error": f"{type(e).__name__}: {e}"}
    return {**sim, "outside_factor": OUTSIDE_FACTOR, "wall_s": time.perf_counter() - t0}


def _write_run_files(ir, cands, outcome, out_dir: Path) -> None:
    """ir.json, bounds.json and weights/<S>.npz: what `cvnlc emit-smt RUN_DIR` re-reads."""
    import numpy as np

    from cvnl_lang.verify.outputs.bind import record_json

    atomic_write_text(out_dir / "ir.json", ir.dumps())
    atomic_write_text(out_dir / "bounds.json", json.dumps(record_json(outcome, ir.strategy.margin), indent=1) + "\n")
    for n, cand in cands.get("neural", {}).items():
        nf = next(iter(cand.functions.values()))
        buf = io.BytesIO()
        np.savez(buf, **{f"{k}{i}": a for i, (W, b) in enumerate(nf.layers) for k, a in (("W", W), ("b", b))})
        atomic_write_bytes(out_dir / "weights" / f"{n}.npz", buf.getvalue())


def _write_smt(entries, out_dir: Path, say) -> None:
    from cvnl_lang.verify.outputs.smt_files import write_answer_files

    manifest = write_answer_files(entries, out_dir)
    rows = manifest["obligations"]
    files = sum(len(r["files"]) for r in rows)
    missing = sorted({reason for r in rows for reason in r["reasons"].values()})
    say(f"  wrote {files} SMT-LIB files for {len(rows)} answers under {out_dir}/smt (manifest.json)")
    for reason in missing[:3]:
        say(f"  note: some answers have no SMT-LIB file in a dialect: {reason}")
