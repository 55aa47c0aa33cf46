"""Coupling-aware training rounds: verify, take the neighbours' certified sets, fine-tune, verify again.

A Zubov net is trained for its subsystem alone: its decrease grad W . f = -Psi (1 - W) fades towards
the boundary of the isolated region of attraction, so the neighbours' coupling terms swamp it long
before the isolated level. A round fine-tunes every subsystem's net on the robust form of Zubov's
equation, grad W . (f_i + sum_j G_ij(x_i, x_j)) = -Psi (1 - W) with each coupling term at its worst
over the neighbour's certified set (the bounding box the verifier itself uses for it, its corners and
points inside), starting from the net of the round before; then the network is verified again.

Everything comes from the model through the compiler: the couplings are printed into one
coupling-aware script per subsystem (the standalone template with its couplings written out), and the
neighbours' boxes go in as a file the script reads (``--couplings``). Each round is a run of its own
(OUT/rounds/<k>/: weights, coupling files, scripts, and a copy of that round's certificate and report),
and each round's certificate stands on its own. The rounds stop when neither the certified area nor the
area of the neural candidates' own reach step grows by ``min_gain``; the final certificate in OUT is that of the best round: its own verification (kept in
memory as the round's ``run``), written once more with the plots and estimates the rounds skip, so it
rests only on that round's decided obligations and is not verified a second time.
"""
from __future__ import annotations

import copy
import hashlib
import json
import shutil
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

from cvnl_lang.fsutil import atomic_write_text

# The fine-tuning of a round, on top of the model's training settings.
ROUND_SETTINGS: dict[str, Any] = {"epochs": 20, "lr": "1e-3", "lr_final": "1e-5", "lbfgs_steps": 500, "restarts": 1,
                                  "coupling_random": 8, "data_weight": "0.1", "box_growth": "1", "target": "certified"}


@dataclass
class RoundResult:
    round: int
    area: float
    result: str
    exit_code: int
    weights: Path
    train_s: float = 0.0
    verify_s: float = 0.0
    areas: dict[str, float] = field(default_factory=dict)
    # the round's verification (``verify.run.job.VerifyRun``), kept while the round is the best so far:
    # the final outputs are written from it
    run: Any = field(default=None, repr=False, compare=False)
    neural_area: float = 0.0   # the largest area of a neural reach step in that round's run


def neighbour_boxes(certificate: dict, growth: Fraction = Fraction(1)) -> dict[str, dict[str, list[float]]]:
    """{subsystem: {"lower": [...], "upper": [...]}}: the bounding box of each subsystem's certified set
    as the final step's chain bounded it (its first iteration, at the certified levels: the later ones
    bound the shrinking sets inside, and nets trained against those lost robustness: vdp10_d3's third
    round fell from 112.47 to 87.52), scaled about the origin by ``growth`` (an ambition for the next
    round) and clipped to the domain box."""
    final = [s for s in certificate.get("steps", []) if s.get("ok") and s.get("source_boxes")]
    if not final:
        return {}
    chosen = [s for s in final if s.get("chosen")] or final
    boxes = chosen[-1]["source_boxes"][0]
    domains = {s["name"]: {st["name"]: (Fraction(st["lo"]), Fraction(st["hi"])) for st in s["states"]}
               for s in certificate["model"]["subsystems"]}
    out = {}
    for sub, box in boxes.items():
        lower, upper = [], []
        for var, (lo, hi) in box.items():
            state = var.split(".", 1)[1]
            dlo, dhi = domains[sub][state]
            lower.append(float(max(dlo, Fraction(lo) * growth)))
            upper.append(float(min(dhi, Fraction(hi) * growth)))
        out[sub] = {"lower": lower, "upper": upper}
    return out


def limit_boxes(report: dict) -> dict[str, dict[str, list[float]]]:
    """The bounding boxes of the report's estimated compositional-limit sets (report/truth.py), where
    it has them: the sets no certificate of this kind can exceed, so a target for the first round."""
    rows = (report.get("truth_estimates") or {}).get("subsystems") or {}
    return {n: r["limit"]["box"] for n, r in rows.items() if (r.get("limit") or {}).get("box")}


def _round_settings(settings: dict, options: dict) -> dict:
    out = copy.deepcopy(settings)
    t = out["training"]
    for key in ("epochs", "lr", "lr_final", "lbfgs_steps", "restarts"):
        t[key] = options[key]
    t["loss_weights"] = dict(t["loss_weights"], data=str(options["data_weight"]))
    t["warm_epochs"] = 0
    out["coupling_aware"] = True
    return out


def plan_round(ir, out_dir: Path, round_no: int, init_dir: Path, boxes: dict, options: dict,
               preset: str | None = None):
    """One coupling-aware job per subsystem with a neural candidate and couplings into it: its script
    (OUT/rounds/<k>/train/<S>.py), its couplings file, and a hash over both and the starting net."""
    from cvnl_lang.compiler.backends.training.emit import TrainingJob, render_script, training_identity
    from cvnl_lang.compiler.backends.training.presets import resolve
    round_dir = Path(out_dir) / "rounds" / str(round_no)
    jobs = []
    for sub in ir.subsystems:
        spec = ir.lyapunov_for(sub.name, "neural")
        sources = sorted({c.source for c in ir.couplings if c.target == sub.name})
        if spec is None or not sources or any(s not in boxes for s in sources):
            continue
        settings = _round_settings(resolve(spec.settings, spec.span, preset=preset), options)
        couplings = {"sources": {s: boxes[s] for s in sources}, "random": int(options["coupling_random"])}
        couplings_text = json.dumps(couplings, indent=1, sort_keys=True) + "\n"
        init = init_dir / f"{sub.name}.pt"
        own, _ = training_identity(sub, settings)
        digest = hashlib.sha256("|".join([own, couplings_text, _file_digest(init)]).encode()).hexdigest()
        script = round_dir / "train" / f"{sub.name}.py"
        couplings_path = round_dir / "couplings" / f"{sub.name}.json"
        atomic_write_text(couplings_path, couplings_text)
        atomic_write_text(script, render_script(ir, sub, [sub.name], digest, settings, couplings=True))
        jobs.append(TrainingJob(sub.name, digest, [sub.name], script, settings,
                                args=("--init", str(init), "--couplings", str(couplings_path))))
    return jobs


def _file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest() if Path(path).is_file() else "missing"


def _pt_weights(ir, weights_dir: Path, into: Path) -> Path:
    """A directory of .pt state_dicts for the nets in ``weights_dir`` (.npz files converted), the
    starting nets of the first round."""
    import torch
    from cvnl_lang.train.weights import state_dict_from_layers, weights_for_subsystems
    layers = weights_for_subsystems(ir, weights_dir)
    into.mkdir(parents=True, exist_ok=True)
    for name, net in layers.items():
        src = Path(weights_dir) / f"{name}.pt"
        if src.is_file():
            shutil.copyfile(src, into / f"{name}.pt")
        else:
            torch.save(state_dict_from_layers(net), into / f"{name}.pt")
    return into


def _area(out: Path) -> tuple[float, dict[str, float], str, float]:
    """(certified area, per subsystem, result, neural area) of the run in ``out``. The neural area is the
    largest a neural reach step certified (0 where none did): the rounds train the nets, so they go on
    while it grows even where another candidate's region is still the larger one."""
    report = json.loads((out / "report.json").read_text())
    cert = json.loads((out / "certificate.json").read_text())
    neural = max((float(r.get("total_area") or 0.0) for r in report.get("rows") or []
                  if str(r.get("step", "")).startswith("reach(neural)") and r.get("ok", True)), default=0.0)
    return (float(report.get("final_total_area") or 0.0), dict(report.get("final_area") or {}), cert["result"],
            neural)


def _keep_round(out: Path, round_dir: Path) -> None:
    for name in ("certificate.json", "report.json", "report.md"):
        if (out / name).is_file():
            shutil.copyfile(out / name, round_dir / name)


def declared_rounds(ir) -> int:
    """The model's `coupling_rounds` (on its neural candidates; the largest where several declare it)."""
    return max((int(ly.settings.get("coupling_rounds", 0)) for ly in ir.lyapunov if ly.kind == "neural"),
               default=0)


def run_rounds(ir, out: Path, *, rounds: int, weights: Path, jobs: int, verify,
               options: dict | None = None, preset: str | None = None, executor=None, log=None,
               progress: bool = True, first_run=None) -> tuple[list[RoundResult], RoundResult]:
    """Rounds 1..``rounds`` after the run already verified in ``out`` with ``weights`` (round 0,
    whose ``VerifyRun`` is ``first_run`` where the caller has it). ``verify(weights_dir)`` verifies
    the model in ``out`` with the given nets and returns its ``VerifyRun`` (or only its exit code).
    Returns (every round's result, the best); the best round's ``run`` is its verification, from
    which the caller writes the final outputs (``verify.outputs.write.write_run``) without
    verifying again. Only the best round so far keeps its ``run``."""
    import time

    from cvnl_lang import progress as reporting
    from cvnl_lang.train.runner import run_jobs
    say = reporting.current() if progress else reporting.SilentReporter()
    options = dict(ROUND_SETTINGS, **(options or {}))
    out = Path(out)
    area, areas, result, neural = _area(out)
    first_report = json.loads((out / "report.json").read_text())
    history = [RoundResult(0, area, result, 0 if result == "certified" else 2, Path(weights), areas=areas,
                           run=first_run, neural_area=neural)]
    say.line(round_line(history[0], history[0]))
    _keep_round(out, _mkdir(out / "rounds" / "0"))
    init_dir = _pt_weights(ir, Path(weights), out / "rounds" / "0" / "weights")
    for k in range(1, rounds + 1):
        cert = json.loads((out / "certificate.json").read_text())
        boxes = neighbour_boxes(cert, Fraction(str(options["box_growth"])))
        if k == 1 and options["target"] == "limit":
            boxes.update(limit_boxes(first_report))
        if not boxes:
            say.line(f"round {k}: not run: round {k - 1} certified no sets for the neighbours to train against")
            break
        planned = plan_round(ir, out, k, init_dir, boxes, options, preset=preset)
        if not planned:
            say.line(f"round {k}: not run: no subsystem with a neural candidate has couplings from certified neighbours")
            break
        say.section(f"round {k} of {rounds}: coupling-aware fine-tuning, then verification")
        weights_dir = out / "rounds" / str(k) / "weights"
        t0 = time.perf_counter()
        run_jobs(planned, weights_dir, jobs=jobs, executor=executor, log=log, progress=progress,
                 cache_dir=out / "weights" / ".cache")
        # subsystems without couplings into them keep the net of the round before
        for sub in ir.subsystems:
            if not (weights_dir / f"{sub.name}.pt").exists() and (init_dir / f"{sub.name}.pt").exists():
                shutil.copyfile(init_dir / f"{sub.name}.pt", weights_dir / f"{sub.name}.pt")
        train_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        say.enter(f"round {k}: verification")
        verified = verify(weights_dir)
        rc, run = (verified, None) if isinstance(verified, int) else (verified.exit_code, verified)
        area, areas, result, neural = _area(out)
        history.append(RoundResult(k, area, result, rc, weights_dir, train_s, time.perf_counter() - t1, areas, run,
                                   neural))
        _keep_round(out, out / "rounds" / str(k))
        say.line(round_line(history[-1], _best(history)))
        _keep_best_run(history)
        if not go_on(history, float(options.get("min_gain", 0.01))):
            if k < rounds:
                say.line(f"rounds stop after round {k}: " + ("it is not certified" if result != "certified" else
                         f"neither the area nor the neural candidates' own area grew by "
                         f"{float(options.get('min_gain', 0.01)):.0%}"))
            break
        init_dir = weights_dir
    best = _best(history)
    _write_summary(out, history, best)
    return history, best


def go_on(history: list[RoundResult], min_gain: float) -> bool:
    """After the last round of ``history``: another round only if it is certified and either the
    certified area or the neural candidates' own reach area grew by ``min_gain`` over every round
    before (the nets may still be gaining while another candidate's region is the larger one)."""
    last, before = history[-1], history[:-1]
    if last.result != "certified":
        return False
    best = max(before, key=lambda r: (r.result == "certified", r.area))
    grew = last.area >= best.area * (1 + min_gain)
    nets_grew = last.neural_area >= max(r.neural_area for r in before) * (1 + min_gain) and last.neural_area > 0
    return grew or nets_grew


def _keep_best_run(history: list[RoundResult]) -> None:
    """Drop the verifications of the rounds that are not the best so far (their nets, contexts and
    answers are no longer needed: the final outputs are the best round's)."""
    best = _best(history)
    for r in history:
        if r is not best:
            r.run = None


def _best(history: list[RoundResult]) -> RoundResult:
    """The certified round with the largest area (the earliest among equals), else the largest."""
    return max(history, key=lambda r: (r.result == "certified", r.area))


def round_line(r: RoundResult, best: RoundResult) -> str:
    """"round 1: certified, area 11.60 (best so far: round 1); fine-tuning 20 s, verification 6 s"."""
    text = f"round {r.round}: {r.result}, area {r.area:.2f}"
    if r.round:
        text += f" (best so far: round {best.round}, area {best.area:.2f})" if best is not r else " (best so far)"
        text += f"; fine-tuning {r.train_s:.0f} s, verification {r.verify_s:.0f} s"
    return text


def _mkdir(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    return path


def _write_summary(out: Path, history: list[RoundResult], best: RoundResult) -> None:
    rows = [{"round": r.round, "area": round(r.area, 4), "result": r.result, "exit": r.exit_code,
             "weights": str(r.weights), "train_s": round(r.train_s, 1), "verify_s": round(r.verify_s, 1),
             "areas": {k: round(v, 4) for k, v in r.areas.items()}} for r in history]
    atomic_write_text(out / "rounds" / "summary.json",
                      json.dumps({"rounds": rows, "final": best.round}, indent=2) + "\n")
