"""Amortised training (compiler/backends/training/amortise.py): instances of a template warm-start
from a trained neighbour. The plan, the hashes, the standalone scripts and the runner's ordering,
on vdp10 (2-D, one parameter) and on a 3-D template family with two parameters."""
from __future__ import annotations

import hashlib
import json
import math
import random
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from cvnl_lang.compiler.backends.training import amortise
from cvnl_lang.compiler.backends.training.emit import emit_training_scripts, plan_training
from cvnl_lang.compiler.ir import (Bin, CouplingIR, LyapunovIR, Num, StateIR, StrategyIR, SubsystemIR, SystemIR,
                                   Var)
from cvnl_lang.diagnostics import ModelError
from cvnl_lang.train.runner import train_all
from train_helpers import TINY, vdp10_tiny

DATA = Path(__file__).resolve().parent / "data" / "amortise"


def reactor(name: str, k: str, a: str) -> SubsystemIR:
    """A 3-D template instance: x' = -k x + y,  y' = -x - y,  z' = -a z - x y (Hurwitz at 0 for k, a > 0)."""
    x, y, z = Var(name, "x"), Var(name, "y"), Var(name, "z")
    return SubsystemIR(name, "Reactor", {"k": k, "a": a},
                       (StateIR("x", "-1", "1"), StateIR("y", "-1", "1"), StateIR("z", "-1", "1")),
                       {"x": Bin("+", Bin("*", Num("-" + k), x), y),
                        "y": Bin("-", Bin("*", Num("-1"), x), y),
                        "z": Bin("-", Bin("*", Num("-" + a), z), Bin("*", x, y))})


def reactors(params=(("1", "1"), ("1.5", "1"), ("2", "2"), ("1.1", "1.9"), ("1", "1"))) -> SystemIR:
    subs = tuple(reactor(f"R{i + 1}", k, a) for i, (k, a) in enumerate(params))
    names = tuple(s.name for s in subs)
    cps = tuple(CouplingIR(names[i], names[(i + 1) % len(names)], "x",
                           Bin("*", Num("0.01"), Var(names[(i + 1) % len(names)], "y"))) for i in range(len(names)))
    return SystemIR("reactors", subs, cps, (LyapunovIR("neural", names, TINY),), StrategyIR())


def test_farthest_point_parents_are_nearest_predecessors():
    rng = random.Random(4)
    for n in (1, 2, 5, 17):
        vectors = [[rng.uniform(0, 3), rng.uniform(-1, 1)] for _ in range(n)]
        order, parent = amortise.farthest_point_parents(vectors)
        assert sorted(order) == list(range(n)) and order[0] == 0
        assert set(parent) == set(order[1:])
        spans = [max(c) - min(c) for c in zip(*vectors)]
        scaled = [[x / s for x, s in zip(v, spans) if s > 0] for v in vectors]
        for pos, i in enumerate(order[1:], start=1):
            before = order[:pos]
            assert parent[i] in before
            best = min(math.dist(scaled[i], scaled[j]) for j in before)
            assert math.dist(scaled[i], scaled[parent[i]]) == pytest.approx(best, abs=1e-12)
            # farthest point: no later point is farther from the chosen ones than this one was
            for later in order[pos + 1:]:
                assert min(math.dist(scaled[later], scaled[j]) for j in before) <= \
                    min(math.dist(scaled[i], scaled[j]) for j in before) + 1e-12


def test_vdp10_plan_one_scratch_job_and_a_tree():
    jobs = plan_training(vdp10_tiny())
    assert [j.name for j in jobs] == ["S1", "S2", "S3", "S4", "S5", "S7", "S8", "S10"]  # twins still share a job
    scratch = [j for j in jobs if j.parent is None]
    assert [j.name for j in scratch] == ["S1"]
    by_name = {j.name: j for j in jobs}
    for job in jobs:  # every chain of parents ends at the scratch job: a tree
        seen, at = set(), job
        while at.parent is not None:
            assert at.name not in seen
            seen.add(at.name)
            at = by_name[at.parent]
        assert at.name == "S1"
    s1, s2 = by_name["S1"].settings["training"], by_name["S2"].settings["training"]
    assert s2["epochs"] == min(s1["warm_epochs"], s1["epochs"]) and s2["restarts"] == 1
    assert s2["lbfgs_steps"] == min(s1["warm_lbfgs_steps"], s1["lbfgs_steps"]) and s2["lr"] == s1["warm_lr"]
    # mu = 2.4 is farthest from S1's 1.25, so S2 comes second and starts from S1
    assert by_name["S2"].parent == "S1"
    assert by_name["S7"].parent == "S1"  # mu = 0.62: nearer 1.25 than 2.4


def test_hashes_cover_the_parent_and_independent_training_is_unchanged():
    ir = vdp10_tiny()
    warm = {j.name: j for j in plan_training(ir)}
    cold = {j.name: j for j in plan_training(ir, amortised=False)}
    assert warm["S1"].hash == cold["S1"].hash  # the scratch job is the independent one
    assert all(cold[n].parent is None for n in cold)
    assert all(warm[n].hash != cold[n].hash for n in warm if n != "S1")
    # another mu for S1 changes S1's job, hence every job that descends from it
    subs = tuple(replace(s, params={"mu": "1.26"}, equations={
        k: _renumber(e, "1.25", "1.26") for k, e in s.equations.items()}) if s.name == "S1" else s
        for s in ir.subsystems)
    moved = {j.name: j for j in plan_training(replace(ir, subsystems=subs))}
    assert all(moved[n].hash != warm[n].hash for n in warm)


def _renumber(e, old, new):
    if isinstance(e, Num):
        return Num(new) if e.text == old else e
    if isinstance(e, Bin):
        return Bin(e.op, _renumber(e.left, old, new), _renumber(e.right, old, new))
    if hasattr(e, "base"):
        return type(e)(_renumber(e.base, old, new), e.exponent)
    return e


def test_families_need_the_same_template_box_and_settings():
    ir = reactors()
    jobs = {j.name: j for j in plan_training(ir)}
    assert "R5" not in jobs and jobs["R1"].subsystems == ["R1", "R5"]  # identical twins: one job
    assert [n for n, j in jobs.items() if j.parent is None] == ["R1"]
    # another box makes another family; no template makes none
    subs = list(ir.subsystems)
    subs[2] = replace(subs[2], states=(StateIR("x", "-2", "2"),) + subs[2].states[1:])
    subs[3] = replace(subs[3], template=None)
    jobs = {j.name: j for j in plan_training(replace(ir, subsystems=tuple(subs)))}
    assert jobs["R3"].parent is None and jobs["R4"].parent is None and jobs["R2"].parent == "R1"
    # the paper preset trains every instance from scratch
    paper = dict(TINY, preset="paper", training={"seed": 3, "epochs": 1, "collocation": 64, "data": 16, "batch": 32})
    ir_paper = replace(ir, lyapunov=(LyapunovIR("neural", tuple(s.name for s in ir.subsystems), paper),))
    assert all(j.parent is None for j in plan_training(ir_paper))


def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_reactor_family_trains_in_order_and_children_start_from_their_parent(tmp_path):
    """3-D, two parameters: the runner trains the scratch job first, each child from its parent's
    saved net (the child's metadata names the file and its sha256); a second run skips them all."""
    ir = reactors()
    log: list = []
    paths = train_all(ir, tmp_path, jobs=2, progress=False, log=log)
    assert sorted(paths) == ["R1", "R2", "R3", "R4", "R5"]
    jobs = {j.name: j for j in plan_training(ir)}
    weights = tmp_path / "weights"
    finished = [e["job"] for e in log if e.get("event") == "done"]
    for name, job in jobs.items():
        meta = json.loads((weights / f"{name}.json").read_text())
        assert meta["hash"] == job.hash
        if job.parent is None:
            assert meta["init"] is None
        else:
            assert meta["init"] == {"file": f"{job.parent}.pt", "sha256": _sha(weights / f"{job.parent}.pt")}
            assert finished.index(job.parent) < finished.index(name)
            assert meta["settings"]["epochs"] == job.settings["training"]["epochs"]
    again: list = []
    train_all(ir, tmp_path, jobs=2, progress=False, log=again)
    assert sorted(e["job"] for e in again if e["event"] == "skipped") == sorted(jobs)


@pytest.mark.slow
def test_child_script_is_standalone_and_refuses_a_missing_or_wrong_parent(tmp_path):
    jobs = {j.name: j for j in emit_training_scripts(reactors(), tmp_path)}
    child = next(j for j in jobs.values() if j.parent is not None)
    out = tmp_path / "w"

    def run(script, *extra):
        return subprocess.run([sys.executable, str(script), "--out", str(out), "--progress", "jsonl", *extra],
                              capture_output=True, text=True, timeout=300)

    missing = run(child.script)
    assert missing.returncode != 0 and f"train {child.parent} first" in missing.stderr
    assert "Traceback" not in missing.stderr
    assert run(jobs[child.parent].script).returncode == 0  # the parent, standalone
    if jobs[child.parent].parent is not None:
        pytest.skip("the chosen child's parent is itself a child")
    meta = json.loads((out / f"{child.parent}.json").read_text())
    (out / f"{child.parent}.json").write_text(json.dumps(dict(meta, hash="0" * 64)))
    wrong = run(child.script)
    assert wrong.returncode != 0 and "is not the" in wrong.stderr
    (out / f"{child.parent}.json").write_text(json.dumps(meta))
    ok = run(child.script)
    assert ok.returncode == 0, ok.stderr
    assert json.loads((out / f"{child.name}.json").read_text())["init"]["sha256"] == _sha(out / f"{child.parent}.pt")
    # --init with a net of another architecture is refused with a message
    torch.save({"layers.0.weight": torch.zeros(2, 2)}, tmp_path / "bad.pt")
    bad = run(child.script, "--init", str(tmp_path / "bad.pt"))
    assert bad.returncode != 0 and "not a net of this architecture" in bad.stderr


@pytest.mark.slow
def test_a_failed_parent_stops_its_children_with_a_diagnostic(tmp_path, monkeypatch):
    from cvnl_lang.train import runner
    real = runner._run_job

    def failing(job, *a, **kw):
        if job.parent is None:
            return 1, "boom"
        return real(job, *a, **kw)

    monkeypatch.setattr(runner, "_run_job", failing)
    with pytest.raises(ModelError) as err:
        train_all(reactors(), tmp_path, jobs=2, progress=False)
    text = "\n".join(str(d.message) + " " + " ".join(d.notes) for d in err.value.diagnostics)
    assert "R1" in text and "whose training failed" in text
    assert not list((tmp_path / "weights").glob("*.pt"))


@pytest.mark.slow
def test_run_with_a_scheduler_trains_the_family_in_waves_on_the_cluster(tmp_path):
    """`cvnlc run --scheduler ADDRESS` on a Dask LocalCluster: the training scripts run as cluster
    tasks, the scratch job's wave before its children's, each child from its parent's net; then the
    obligations go to the same cluster and the run ends with a result."""
    pytest.importorskip("distributed")
    from distributed import get_task_stream
    from cvnl_lang.cli import main
    from cvnl_lang.verify.executors import local_cluster

    model = DATA / "decay3.net"
    out = tmp_path / "run"
    with local_cluster(n_workers=2) as executor:
        address = executor.client.scheduler.address
        with get_task_stream(executor.client) as stream:
            rc = main(["run", str(model), "-o", str(out), "--scheduler", address, "--epochs", "1",
                       "--collocation", "256", "--data", "64", "--no-plots", "--no-estimates"])
        tasks = [t for t in stream.data if str(t["key"]).startswith(("_command_task", "('_command_task"))]
    assert rc in (0, 2)
    assert len(tasks) == 3  # three distinct subsystems, each trained once, on the cluster
    manifest = json.loads((out / "train" / "manifest.json").read_text())
    parents = {j["name"]: j["parent"] for j in manifest["jobs"]}
    assert parents == {"L1": None, "L2": "L1", "L3": "L1"}
    weights = out / "weights"
    metas = {n: json.loads((weights / f"{n}.json").read_text()) for n in parents}
    for name in ("L2", "L3"):
        assert metas[name]["init"] == {"file": "L1.pt", "sha256": _sha(weights / "L1.pt")}
    # the children's wave started after the scratch job's finished
    start = {t["key"]: min(s["start"] for s in t["startstops"]) for t in tasks}
    stop = {t["key"]: max(s["stop"] for s in t["startstops"]) for t in tasks}
    first = min(start, key=start.get)
    assert all(start[k] >= stop[first] for k in start if k != first)
    cert = json.loads((out / "certificate.json").read_text())
    assert cert["result"] in ("certified", "unknown")
