"""Write one standalone Zubov training script per distinct subsystem (jinja2, StrictUndefined).

Subsystems that lower to the same equations (compared after renaming their states' subsystem
away), the same box, parameters and effective training settings share one script and one
training run; they are found by a content hash, so vdp10's two mu = 0.81 oscillators train once.
The hash also covers the template's text, so a changed template retrains. Instances of one template
with other parameters warm-start from one another (see amortise.py): such a job names its parent,
and its script starts from the parent's weights.
"""
from __future__ import annotations

from cvnl_lang.fsutil import atomic_write_text

import hashlib
import json
import os
import pprint
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cvnl_lang.compiler.backends.training import amortise
from cvnl_lang.compiler.backends.training.presets import resolve
from cvnl_lang.compiler.backends.training.torch_printer import TorchPrinter, local_names, number_text
from cvnl_lang.compiler.ir import Num, SubsystemIR, SystemIR
from cvnl_lang.diagnostics import Diagnostic, ModelError

TEMPLATE_NAME = "zubov_train.py.j2"
TEMPLATE_DIR = Path(__file__).resolve().parent
PSI_TEXT = {"alpha_one_plus_w": "alpha (1 + W) |x|^2", "alpha": "alpha |x|^2"}


@dataclass
class TrainingJob:
    name: str                 # script stem: the first subsystem it trains
    hash: str                 # content hash (sha256 hex) of dynamics, box, settings and template
    subsystems: list[str]
    script: Path
    settings: dict[str, Any] = field(default_factory=dict)  # effective settings (see settings.resolve)
    parent: str | None = None  # the job whose trained net this one starts from (amortise.py)
    args: tuple[str, ...] = ()  # more command-line arguments of the script (coupling-aware rounds)

    def to_json(self, base: Path | None = None) -> dict:
        script = os.path.relpath(self.script, base) if base is not None else str(self.script)
        return {"name": self.name, "hash": self.hash, "subsystems": list(self.subsystems),
                "script": script.replace(os.sep, "/"), "settings": self.settings, "parent": self.parent}


def _template():
    import jinja2
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)), undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True,
                             autoescape=False)
    return env.get_template(TEMPLATE_NAME)


def _template_digest() -> str:
    return hashlib.sha256((TEMPLATE_DIR / TEMPLATE_NAME).read_bytes()).hexdigest()


def _literal(value: Any) -> str:
    """A deterministic Python literal of plain data (str/int/float/bool/None, lists, dicts)."""
    def check(v):
        if isinstance(v, dict):
            for k, x in v.items():
                if not isinstance(k, str):
                    raise TypeError(f"non-string key {k!r}")
                check(x)
        elif isinstance(v, (list, tuple)):
            for x in v:
                check(x)
        elif not (v is None or isinstance(v, (str, int, float, bool))):
            raise TypeError(f"not plain data: {v!r}")
    check(value)
    return pprint.pformat(value, indent=1, width=100, sort_dicts=True, compact=True)


def _dynamics(sub: SubsystemIR) -> dict[str, Any]:
    printer = TorchPrinter(sub)
    names = local_names(sub)
    missing = [s for s in sub.state_names if s not in sub.equations]
    if missing:
        raise ModelError([Diagnostic("E202", f"{sub.name} has no equation for {', '.join(missing)}", sub.span)])
    taken = set(names.values())
    deriv = {}
    for i, st in enumerate(sub.state_names):
        d = f"d{names[st]}"
        deriv[st] = d if d not in taken and d not in deriv.values() else f"rate_{i}"
    unpack = [f"{names[st]} = x[:, {i}]  # {sub.name}.{st}" for i, st in enumerate(sub.state_names)]
    eqs = [f"{deriv[st]} = {printer.print(sub.equations[st])}" for st in sub.state_names]
    return {"unpack_lines": unpack, "equation_lines": eqs, "derivative_names": [deriv[s] for s in sub.state_names]}


def _box(sub: SubsystemIR) -> tuple[list[float], list[float], list[str], list[str]]:
    lo_text = [number_text(Num(s.lo)) for s in sub.states]
    hi_text = [number_text(Num(s.hi)) for s in sub.states]
    for s, lo, hi in zip(sub.states, lo_text, hi_text):
        if not (Num(s.lo).value < 0 < Num(s.hi).value):
            raise ModelError([Diagnostic("E203", f"the domain of {sub.name}.{s.name} must contain the origin "
                                                 f"strictly inside for Zubov training", s.span or sub.span)])
    return lo_text, hi_text, [s.lo for s in sub.states], [s.hi for s in sub.states]


def training_identity(sub: SubsystemIR, settings: dict) -> tuple[str, dict]:
    """What makes two subsystems train identically, and its hash. The subsystem name is left out
    (the printer writes states by local name only)."""
    dyn = _dynamics(sub)
    lo, hi, _, _ = _box(sub)
    ident = {"states": sub.state_names, "lower": lo, "upper": hi, "equations": dyn["equation_lines"],
             "params": sub.params, "settings": settings, "template": _template_digest()}
    digest = hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()
    return digest, ident


def _neural_spec(ir: SystemIR, sub: SubsystemIR):
    return ir.lyapunov_for(sub.name, "neural")


@dataclass
class PlannedJob:
    name: str
    hash: str
    subsystems: list[str]
    settings: dict
    parent: str | None = None


def plan_training(ir: SystemIR, *, preset: str | None = None, overrides: dict | None = None,
                  amortised: bool = True) -> list[PlannedJob]:
    """One job per distinct subsystem with a neural candidate, in model order; with ``amortised``, the
    instances of a template family after its first warm-start from a neighbour (amortise.py)."""
    groups: dict[str, PlannedJob] = {}
    for sub in ir.subsystems:
        spec = _neural_spec(ir, sub)
        if spec is None:
            continue
        settings = resolve(spec.settings, spec.span, preset=preset, overrides=overrides)
        digest, _ = training_identity(sub, settings)
        if digest not in groups:
            groups[digest] = PlannedJob(sub.name, digest, [], settings)
        groups[digest].subsystems.append(sub.name)
    jobs = list(groups.values())
    if amortised:
        _warm_start_families(ir, jobs)
    return jobs


def _warm_start_families(ir: SystemIR, jobs: list[PlannedJob]) -> None:
    """Give every job of a family after its first a parent, fine-tuning settings and a hash that
    covers the parent's."""
    families: dict[str, list[PlannedJob]] = {}
    for job in jobs:
        key = amortise.family_key(ir.subsystem(job.name), job.settings)
        if key is not None:
            families.setdefault(key, []).append(job)
    for members in families.values():
        if len(members) < 2:
            continue
        order, parent = amortise.farthest_point_parents(
            [amortise.parameter_vector(ir.subsystem(j.name)) for j in members])
        for index in order[1:]:
            job, source = members[index], members[parent[index]]
            job.settings = amortise.warm_settings(job.settings)
            own, _ = training_identity(ir.subsystem(job.name), job.settings)
            job.parent = source.name
            job.hash = hashlib.sha256(f"{own}:warm-start:{source.hash}".encode()).hexdigest()


def plan_jobs(ir: SystemIR, *, preset: str | None = None, overrides: dict | None = None,
              amortised: bool = True) -> list[tuple[str, str, list[str], dict]]:
    """(name, hash, subsystems, settings) per distinct subsystem with a neural candidate, in model order."""
    return [(j.name, j.hash, j.subsystems, j.settings)
            for j in plan_training(ir, preset=preset, overrides=overrides, amortised=amortised)]


def coupling_terms(ir: SystemIR, sub: SubsystemIR) -> list[dict[str, Any]]:
    """The couplings into ``sub`` as the template prints them (coupling-aware scripts)."""
    from cvnl_lang.compiler.backends.training.torch_printer import CouplingPrinter
    out = []
    for c in ir.couplings:
        if c.target != sub.name:
            continue
        source = ir.subsystem(c.source)
        out.append({"source_literal": _literal(c.source), "index": sub.state_names.index(c.state),
                    "expr": CouplingPrinter(sub, source).print(c.expr),
                    "comment": f"the coupling from {c.source} into {sub.name}.{c.state}"})
    return out


def render_script(ir: SystemIR, sub: SubsystemIR, subsystems: list[str], digest: str, settings: dict,
                  parent: tuple[str, str] | None = None, couplings: bool = False) -> str:
    """The script's text; ``parent`` = (name, hash) of the job whose weights it starts from;
    ``couplings``: print the couplings into ``sub`` (coupling-aware training, one subsystem)."""
    dyn = _dynamics(sub)
    lo, hi, _, _ = _box(sub)
    dynamics_hash = hashlib.sha256(json.dumps({"states": sub.state_names, "lower": lo, "upper": hi,
                                               "equations": dyn["equation_lines"]}, sort_keys=True).encode()).hexdigest()
    context = {
        "name": sub.name, "network": ir.network, "dynamics_hash": dynamics_hash, "subsystems": subsystems, "hash": digest,
        "script_name": f"{sub.name}.py", "activation": settings["activation"],
        "psi": settings["zubov"]["psi"], "psi_text": PSI_TEXT[settings["zubov"]["psi"]],
        "alpha": number_text(Num(settings["zubov"]["alpha"])), "dim": sub.dim,
        "subsystems_literal": _literal(subsystems), "states_literal": _literal(sub.state_names),
        "lower_literal": "[" + ", ".join(lo) + "]", "upper_literal": "[" + ", ".join(hi) + "]",
        "hidden_literal": _literal(settings["hidden"]), "settings_literal": _literal(settings["training"]),
        "init_from_literal": _literal(parent[0] if parent else None),
        "init_from": parent[0] if parent else "",
        "couplings": coupling_terms(ir, sub) if couplings else [],
        "init_hash_literal": _literal(parent[1] if parent else None),
        **dyn,
    }
    return _template().render(**context)


def _atomic_write(path: Path, text: str) -> None:
    atomic_write_text(path, text)


def emit_training_scripts(ir: SystemIR, out_dir: Path, *, preset: str | None = None,
                          overrides: dict | None = None, amortised: bool = True) -> list[TrainingJob]:
    """Write out_dir/train/<name>.py per distinct subsystem and out_dir/train/manifest.json.

    ``overrides`` (epochs/collocation/data) are baked into the scripts' settings, so a smoke
    run is a different job (hash) from the real one. ``amortised=False`` trains every instance of a
    template from scratch.
    """
    out_dir = Path(out_dir)
    train_dir = out_dir / "train"
    jobs: list[TrainingJob] = []
    planned = plan_training(ir, preset=preset, overrides=overrides, amortised=amortised)
    hashes = {j.name: j.hash for j in planned}
    for job in planned:
        sub = ir.subsystem(job.name)
        script = train_dir / f"{job.name}.py"
        parent = (job.parent, hashes[job.parent]) if job.parent else None
        _atomic_write(script, render_script(ir, sub, job.subsystems, job.hash, job.settings, parent))
        jobs.append(TrainingJob(job.name, job.hash, job.subsystems, script, job.settings, job.parent))
    manifest = {"network": ir.network, "jobs": [j.to_json(train_dir) for j in jobs],
                "subsystems": {s: j.name for j in jobs for s in j.subsystems}}
    _atomic_write(train_dir / "manifest.json", json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return jobs
